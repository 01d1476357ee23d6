"""Training checkpoints: what they hold, writing them atomically, reading them safely.

A checkpoint (``torch.save`` of plain data and tensors, read back with
``weights_only=True``) holds: ``format``, ``method``, ``model_config`` (the
architecture), ``model_state``, ``optimizer_state`` (Adam inside Lookahead, with the
slow weights), ``epoch`` (finished epochs), the early-stopping state (``selection``: the val metric,
``best_val``, ``best_epoch``), ``dataset`` (id and spec sha256 of the training data),
``condition``, ``split_sizes``, ``input`` (which recovery produced the training inputs,
and the sha256 of those images), ``frame_size`` (height, width of the training frames;
absent from checkpoints written before it was recorded), the training ``settings``,
``versions`` (rsobench, torch) and ``val_curve`` (one row per epoch: train loss, the val
metrics, seconds).
Pose checkpoints also hold ``backbone_weights`` (where the initial weights came from).

:class:`TrainedMethod` is the base of the benchmark methods that load one.
"""

from __future__ import annotations

import io
from pathlib import Path

from ..errors import SpecError
from ..files import atomic_write, sha256_file

FORMAT = "rsobench-checkpoint-2"
CHECKPOINTS_DIR = "checkpoints"


def save_checkpoint(path: Path, checkpoint: dict) -> None:
    """Write a checkpoint under a temporary name, then rename it into place."""
    import torch

    buffer = io.BytesIO()
    torch.save({"format": FORMAT, **checkpoint}, buffer)
    atomic_write(path, lambda tmp: tmp.write_bytes(buffer.getvalue()))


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


class TrainedMethod:
    """A benchmark method that runs a network trained by ``rsobench train``.

    Subclasses set ``name`` and ``task`` and implement :meth:`build_model` (the network
    that a checkpoint's ``model_config`` names) and :meth:`run_folder` (where ``rsobench
    train`` puts the runs of a preset by default).

    Parameters
    ----------
    preset : str
        The preset the checkpoint must be of.
    checkpoint : path
        A ``best.pt`` or ``last.pt`` written by ``rsobench train``.
    batch_size : int
        Images per forward pass.
    device : {"auto", "cpu", "cuda"}
    """

    name = ""

    def __init__(self, preset: str, checkpoint: str | None = None, batch_size: int = 8, device: str = "auto"):
        from .train import changed_settings, resolve_device

        if checkpoint is None:
            raise SpecError("--checkpoint", None, f"a checkpoint file; train one with `rsobench train {self.name} "
                                                  "--dataset PATH`")
        data = load_checkpoint(checkpoint, "--checkpoint", self.name)
        if data["settings"]["preset"] != preset:
            raise SpecError("--checkpoint", str(checkpoint), f"a checkpoint of preset {preset!r} (this one is of "
                                                             f"{data['settings']['preset']!r}); pass preset=...")
        try:
            model = self.build_model(data)
            model.load_state_dict(data["model_state"])
        except (TypeError, KeyError, RuntimeError, SpecError) as exc:
            raise SpecError("--checkpoint", str(checkpoint), f"weights of the architecture it names "
                                                             f"({str(exc).splitlines()[0][:120]})") from None
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        self.batch_size = int(batch_size)
        self.checkpoint_sha256 = sha256_file(checkpoint)
        self.frame_size = tuple(data["frame_size"]) if "frame_size" in data else None   # (height, width)
        self.training = {k: data.get(k) for k in ("dataset", "condition", "input", "epoch", "best_epoch", "selection",
                                                  "best_val", "settings", "backbone_weights")}
        self.checkpoint_info = {"path": str(checkpoint), "sha256": self.checkpoint_sha256, **self.training}
        # the settings the run changed from its preset: the label names them as the run folder does
        self.params = {"preset": preset, **changed_settings(self.name, data["settings"]), "checkpoint": str(checkpoint)}

    def build_model(self, data: dict):
        """The untrained network of a checkpoint's ``model_config``."""
        raise NotImplementedError

    @classmethod
    def run_folder(cls, manifest: dict, condition: str, preset: str, recovery: dict | None) -> Path:
        """The default run folder of a preset, relative to ``checkpoints/``."""
        raise NotImplementedError

    @classmethod
    def resolve_params(cls, params: dict, dataset: Path, manifest: dict, condition: str,
                       recovery: dict | None = None) -> dict:
        """``params`` with the default checkpoint filled in: the best checkpoint of the
        preset for this dataset and condition (and, for pose, recovery variant ``recovery``:
        its ``name`` and ``label``) under ``checkpoints/``."""
        if params.get("checkpoint"):
            return params
        from ..methods.registry import baseline_params

        preset = params.get("preset", baseline_params(cls.name).get("preset"))
        path = Path(CHECKPOINTS_DIR) / cls.run_folder(manifest, condition, preset, recovery) / "best.pt"
        if not path.is_file():
            extra = f" --recovery {recovery['name']}" if recovery else ""
            raise SpecError("--checkpoint", None, f"a checkpoint: none at {path}; train one with `rsobench train "
                                                  f"{cls.name} --dataset {dataset} --condition {condition}{extra}`")
        return {**params, "checkpoint": str(path)}
