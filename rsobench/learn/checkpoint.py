"""Training checkpoints: what they hold, writing them atomically, reading them safely.

A checkpoint (``torch.save`` of plain data and tensors, read back with
``weights_only=True``) holds: ``format``, ``method``, ``model_config`` (the
architecture), ``model_state``, ``optimizer_state`` (Adam inside Lookahead, with the
slow weights; in ``last.pt`` only, which a resumed run reads: ``best.pt`` is for
inference), ``epoch`` (finished epochs), the early-stopping state (``selection``: the val metric,
``best_val``, ``best_epoch``), ``dataset`` (id and spec sha256 of the training data),
``condition``, ``split_sizes``, ``input`` (which recovery produced the training inputs,
and the sha256 of those images), ``frame_size`` (height, width of the training frames;
absent from checkpoints written before it was recorded), the training ``settings``,
``versions`` (rsobench, torch) and ``val_curve`` (one row per epoch: train loss, the val
metrics, seconds). A method that loads one reports its training budget: epochs, training
samples seen and the seconds of training and validation.
Pose checkpoints also hold ``backbone_weights`` (where the initial weights came from).

:class:`rsobench.learn.trained.TrainedMethod` is the base of the benchmark methods that
load one.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SpecError
from ..files import atomic_write

FORMAT = "rsobench-checkpoint-2"


def save_checkpoint(path: Path, checkpoint: dict) -> None:
    """Write a checkpoint under a temporary name, then rename it into place. It is
    serialised straight into the file: the same bytes as through a buffer in memory, in
    half the time (0.17 s against 0.3-0.7 s for the 180 MB ``last.pt`` of a ResNet18)."""
    import torch

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as file:
            torch.save({"format": FORMAT, **checkpoint}, file)

    atomic_write(path, write)


def load_checkpoint(path: str | Path, field: str = "--checkpoint", method: str | None = None) -> dict:
    """Read a checkpoint written by ``rsobench train``.

    Raises
    ------
    SpecError
        Naming ``field`` and the path, for a missing, truncated or corrupted file, a file
        that is not an rsobench checkpoint, or (with ``method``) a checkpoint of another
        method.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise SpecError(field, str(path), "an existing checkpoint file written by rsobench train")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:       # torch raises RuntimeError, EOFError, pickle and zip errors
        reason = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise SpecError(field, str(path), f"a whole checkpoint written by rsobench train (it is truncated or "
                                          f"corrupted: {reason})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise SpecError(field, str(path), f"a checkpoint written by rsobench train (format {FORMAT})")
    if method is not None and data.get("method") != method:
        raise SpecError(field, str(path), f"a checkpoint of {method} (this one is of {data.get('method')})")
    return data
