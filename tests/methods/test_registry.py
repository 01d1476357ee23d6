"""The method registry and protocols: names, defaults, tasks, user classes, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rsobench.errors import SpecError
from rsobench.methods.base import method_task, restore_output
from rsobench.methods.registry import available_methods, get_method, method_class


class Blank:
    """Neither restore nor predict."""

    def __init__(self):
        self.params = {}


class BadTask:
    task = "segmentation"

    def __init__(self):
        self.params = {}

    def restore(self, images, psf, noise_sigma):
        return images


def test_builtin_names_tasks_and_defaults():
    assert {"none", "arnoldi-tikhonov", "hgmres", "gk-tikhonov", "random"} <= set(available_methods())
    assert get_method("gk-tikhonov").params == {"iterations": 10, "eta": 1.01,        # baselines/gk-tikhonov.toml
                                                "fft_precision": "float32"}
    assert get_method("arnoldi-tikhonov").params["iterations"] == 20
    assert get_method("hgmres", iterations=5).params["iterations"] == 5
    assert get_method("random").params == {"seed": 0}
    assert method_task(get_method("none")) == "recovery" and method_task(get_method("random")) == "pose"
    assert method_class("random").task == "pose"


def test_task_is_checked():
    with pytest.raises(SpecError, match="method = 'random': a recovery method \\(it is a pose method\\)"):
        get_method("random", task="recovery")
    with pytest.raises(SpecError, match="method = 'test_registry:Blank': a class with restore"):
        get_method("test_registry:Blank")
    with pytest.raises(SpecError, match="test_registry:BadTask.task = 'segmentation': 'recovery' or 'pose'"):
        get_method("test_registry:BadTask")


def test_bad_names_and_parameters():
    with pytest.raises(SpecError, match="method = 'richardson-lucy': one of .*gk-tikhonov.*module:Class"):
        get_method("richardson-lucy")
    with pytest.raises(SpecError, match="method = 'no_such_module:X': an importable module:Class"):
        get_method("no_such_module:X")
    with pytest.raises(SpecError, match="module test_registry has no attribute 'Missing'"):
        get_method("test_registry:Missing")
    with pytest.raises(SpecError, match="iterations = 0: an integer from 1 to 500"):
        get_method("gk-tikhonov", iterations=0)
    with pytest.raises(SpecError, match="eta = 0.5: a finite number from 1 to 10"):
        get_method("gk-tikhonov", eta=0.5)
    with pytest.raises(SpecError, match="--param = .*colour.*: parameters that none takes"):
        get_method("none", colour="red")
    with pytest.raises(SpecError, match="seed = -1"):
        get_method("random", seed=-1)


def test_restore_returns_info_instead_of_keeping_state():
    rng = np.random.default_rng(0)
    images = rng.random((3, 32, 32)) * 0.01
    psf = np.zeros((5, 5))
    psf[2, 2] = 1.0
    method = get_method("hgmres", iterations=4)
    restored, info = restore_output(method.restore(images, psf, np.full(3, 1e-3)), images.shape)
    assert restored.shape == images.shape
    assert info["regularization_path"].shape == (3, 4) and info["discrepancy_met"].shape == (3,)
    assert not hasattr(method, "last_info")
    plain, none = restore_output(images, images.shape)          # a user's method that returns an array
    assert plain is not None and none == {}
    with pytest.raises(SpecError, match="restore info\\['x'\\] = 'shape \\(2,\\)': one value per image \\(3\\)"):
        restore_output((images, {"x": np.zeros(2)}), images.shape)
