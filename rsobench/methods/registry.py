"""The registry of benchmark methods, for both tasks.

>>> from rsobench.methods.registry import get_method
>>> method = get_method("gk-tikhonov", iterations=10)       # recovery: restore(images, psf, noise_sigma)
>>> pose = get_method("random", seed=1)                     # pose: predict(images) -> (N, 3, 3)

Names: the built-ins (:data:`BUILTIN`), ``module:Class`` for a user's own class, and
classes that packages register under the entry-point group ``rsobench.methods``. The
protocols are in :mod:`rsobench.methods.base`. Default parameters of the built-ins are in
``baselines/<name>.toml`` (the paper's iteration counts).
"""

from __future__ import annotations

import importlib
from importlib import metadata

from ..errors import SpecError
from .base import method_task
from .pose import NearestTrain, RandomRotation
from .recovery import ArnoldiTikhonov, GKTikhonov, HybridGMRES, NoRecovery

ENTRY_POINT_GROUP = "rsobench.methods"
BUILTIN = {cls.name: cls for cls in (NoRecovery, ArnoldiTikhonov, HybridGMRES, GKTikhonov, RandomRotation,
                                          NearestTrain)}
# learned methods import torch: loaded only when asked for
BUILTIN.update({"unet": "rsobench.learn.recovery:UNetRecovery", "gk-unet": "rsobench.learn.recovery:GKUNetRecovery",
                "resnet18-svd": "rsobench.learn.pose:ResNetPose", "resnet50-svd": "rsobench.learn.pose:ResNet50Pose"})


def baseline_params(name: str) -> dict:
    """Default parameters of a method from its shipped ``baselines/<name>.toml`` (empty if none)."""
    from ..config import load_baseline, shipped_names

    if name not in shipped_names("baselines"):
        return {}
    return dict(load_baseline(name).params)


def available_methods() -> list[str]:
    """Names that :func:`get_method` accepts besides ``module:Class``."""
    names = set(BUILTIN)
    names |= {ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    return sorted(names)


def method_class(name: str):
    """The class behind a method name (built-in, entry point, or ``module:Class``)."""
    if name in BUILTIN:
        found = BUILTIN[name]
        if isinstance(found, str):
            module_name, _, attr = found.partition(":")
            return getattr(importlib.import_module(module_name), attr)
        return found
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            try:
                return ep.load()
            except (ImportError, AttributeError) as exc:
                raise SpecError("method", name, f"an entry point that loads ({ep.value}: {exc})") from None
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise SpecError("method", name, f"an importable module:Class ({exc})") from None
        if not hasattr(module, attr):
            raise SpecError("method", name, f"module {module_name} has no attribute {attr!r}")
        return getattr(module, attr)
    raise SpecError("method", name, f"one of {', '.join(available_methods())}, or module:Class")


def get_method(name: str, task: str | None = None, **params):
    """A method instance: the baseline's defaults from ``baselines/``, overridden by ``params``.

    Parameters
    ----------
    name : str
        A built-in or registered name, or ``module:Class``.
    task : {"recovery", "pose"}, optional
        When given, the method must serve this task.
    """
    cls = method_class(name)
    merged = {**baseline_params(name), **params} if name in BUILTIN else params
    try:
        method = cls(**merged)
    except TypeError as exc:
        raise SpecError("--param", merged, f"parameters that {name} takes ({exc})") from None
    found = method_task(method, name)
    if task is not None and found != task:
        raise SpecError("method", name, f"a {task} method (it is a {found} method)")
    return method
