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


def test_method_labels():
    import hashlib
    import json

    from rsobench.methods.store import method_label

    defaults = get_method("gk-tikhonov").params
    assert method_label("gk-tikhonov") == method_label("gk-tikhonov", defaults) == "gk-tikhonov"
    changed = json.dumps({"iterations": 5}, sort_keys=True, separators=(",", ":"))
    assert method_label("gk-tikhonov", {**defaults, "iterations": 5}) == \
        f"gk-tikhonov-{hashlib.sha256(changed.encode()).hexdigest()[:8]}"
    assert method_label("gk-tikhonov", noise="oracle", kernel="effective") == \
        "gk-tikhonov-oracle-noise-effective-kernel"
    assert method_label("unet", {"preset": "cpu"}) == "unet-cpu"
    assert method_label("unet", {"preset": "cpu", "checkpoint": "/x/best.pt", "device": "cuda",
                                 "batch_size": 2}) == "unet-cpu"        # where and how, not what
    assert method_label("unet", {"preset": "paper"}) == "unet-paper"
    assert method_label("my_module:Mine", {"a": 1}).startswith("my_module-Mine-")


def test_a_method_registered_by_an_installed_distribution(tmp_path, tiny_dataset):
    import json
    import subprocess
    import sys
    import textwrap

    source = tmp_path / "src"
    (source / "rsobench_quarter").mkdir(parents=True)
    (source / "rsobench_quarter" / "__init__.py").write_text(textwrap.dedent("""
        import numpy as np

        class Quarter:
            task = "recovery"

            def __init__(self, factor=0.25):
                self.params = {"factor": factor}

            def restore(self, images, psf, noise_sigma):
                return np.asarray(images) * self.params["factor"]
    """))
    (source / "pyproject.toml").write_text(textwrap.dedent("""
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"

        [project]
        name = "rsobench-quarter"
        version = "0.1"

        [project.entry-points."rsobench.methods"]
        quarter = "rsobench_quarter:Quarter"
    """))
    site = tmp_path / "site"
    pip = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                          "--no-index", "--target", str(site), str(source)], capture_output=True, text=True,
                         timeout=300)
    assert pip.returncode == 0, pip.stderr
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}
    rsobench = [sys.executable, "-m", "rsobench.cli"]
    listed = subprocess.run([*rsobench, "list", "methods"], capture_output=True, text=True, env=env, timeout=120)
    assert listed.returncode == 0 and any(line.split()[:2] == ["quarter", "recovery"]
                                          for line in listed.stdout.splitlines()), listed.stdout
    run = subprocess.run([*rsobench, "evaluate", "quarter", "--dataset", str(tiny_dataset), "--param", "factor=0.5",
                          "--out", str(tmp_path / "results"), "--no-progress"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    record = json.loads(next((tmp_path / "results").rglob("recovery/quarter-*.json")).read_text())
    assert record["method"]["name"] == "quarter" and record["method"]["params"] == {"factor": 0.5}
    assert record["method"]["class"].startswith("rsobench_quarter")
