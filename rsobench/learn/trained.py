"""The base of the benchmark methods that run a network trained by ``rsobench train``.

A method loads a checkpoint (:mod:`rsobench.learn.checkpoint`) and reports its training
provenance and budget; by default it takes the best checkpoint of its preset under
``checkpoints/`` (:meth:`TrainedMethod.resolve_params`). ``unet`` and ``gk-unet``
(:mod:`rsobench.learn.recovery`), ``resnet18-svd`` and ``resnet50-svd``
(:mod:`rsobench.learn.pose`) are built on it.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SpecError
from ..files import sha256_file
from .checkpoint import load_checkpoint
from .train import changed_settings, resolve_device

CHECKPOINTS_DIR = "checkpoints"


def training_budget(path: Path, data: dict) -> dict:
    """What the run behind a checkpoint cost: ``epochs`` trained, training ``samples_seen``
    and ``train_seconds`` (training and the val pass of every epoch), read from the
    ``last.pt`` beside a ``best.pt`` of the same run (the run went on after its best
    epoch), and ``selected_epoch``, the epoch of these weights."""
    run = data
    last = path.with_name("last.pt")
    if path.name != "last.pt" and last.is_file():
        later = load_checkpoint(last, "--checkpoint", data.get("method"))
        if later.get("settings") == data.get("settings") and later.get("dataset") == data.get("dataset"):
            run = later
    curve = run.get("val_curve") or []
    epochs = int(run.get("epoch") or 0)
    return {"epochs": epochs, "selected_epoch": data.get("epoch"),
            "samples_seen": epochs * int((run.get("split_sizes") or {}).get("train", 0)),
            "train_seconds": float(sum(row.get("seconds", 0.0) for row in curve))}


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
                                                  "best_val", "settings", "backbone_weights", "precision_ran")}
        self.training["budget"] = training_budget(Path(checkpoint), data)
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
