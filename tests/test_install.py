"""The wheel: built from the checkout, installed elsewhere, used outside the checkout.

The installed copy must carry the shipped specs and baseline defaults (read with
``importlib.resources``), list them, resolve ``--spec iss-small`` inside itself and give
the same method labels as the checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import DATASETS, REPO

# Run in the installed copy, from a folder outside the checkout.
_PROBE = """
import json, sys
sys.path.insert(0, {site!r})
import rsobench
from rsobench.config import shipped_names
from rsobench.dataset.spec import find_spec, load_spec
from rsobench.methods.registry import baseline_params
from rsobench.methods.store import method_label
spec_path = find_spec("iss-small")
spec = load_spec(spec_path)
print(json.dumps({{
    "rsobench": rsobench.__file__,
    "spec_path": str(spec_path),
    "spec": [spec.name, spec.description, spec.sha256()],
    "specs": shipped_names("datasets"),
    "baselines": shipped_names("baselines"),
    "params": baseline_params("gk-tikhonov"),
    "labels": [method_label("gk-tikhonov", {{"iterations": 10}}), method_label("gk-tikhonov", {{"iterations": 5}})],
}}))
"""
_LIST = "import sys; sys.path.insert(0, {site!r}); from rsobench.cli import main; sys.exit(main({argv!r}))"


def _source_files() -> list[str]:
    """The files of a fresh clone plus uncommitted work (what git does not ignore)."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                         capture_output=True, text=True, timeout=30)
    if out.returncode != 0:
        pytest.skip(f"git ls-files failed: {out.stderr.strip()}")
    return [name for name in out.stdout.split("\0") if name and (REPO / name).is_file()]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel built from a copy of the checkout and installed with ``pip --target``."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "src"
    for name in _source_files():   # a copy, so the build leaves nothing in the checkout
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, src / name)
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    build = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", str(tmp / "dist"), "."],
                           cwd=src, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    (wheel,) = (tmp / "dist").glob("rsobench-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    for kind, folder in (("datasets", DATASETS), ("baselines", REPO / "baselines")):
        for path in folder.glob("*.toml"):
            assert f"rsobench/_shipped/{kind}/{path.name}" in names
    site = tmp / "site"
    install = subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)],
                             capture_output=True, text=True, timeout=300)
    assert install.returncode == 0, install.stdout + install.stderr
    return site


def _run(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RSOBENCH_SPECS")}
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=120)


def test_installed_copy_lists_specs_and_methods(installed, tmp_path):
    from rsobench.config import load_baseline, shipped_names
    from rsobench.dataset.spec import load_spec

    assert not (REPO / "rsobench" / "_shipped").exists()
    specs = _run(_LIST.format(site=str(installed), argv=["list", "specs"]), tmp_path)
    assert specs.returncode == 0, specs.stderr
    lines = {line.split()[0]: line for line in specs.stdout.splitlines()}
    assert set(lines) == set(shipped_names("datasets"))
    assert load_spec(DATASETS / "iss-small.toml").description in lines["iss-small"]

    methods = _run(_LIST.format(site=str(installed), argv=["list", "methods"]), tmp_path)
    assert methods.returncode == 0, methods.stderr
    rows = {line.split()[0]: line.split()[1:] for line in methods.stdout.splitlines()}
    assert rows["gk-tikhonov"][0] == "recovery" and "iterations=10" in rows["gk-tikhonov"]
    assert "iterations=20" in rows["arnoldi-tikhonov"]
    assert rows["none"] == ["recovery"]
    assert load_baseline("gk-tikhonov").params["iterations"] == 10


def test_installed_copy_finds_shipped_files(installed, tmp_path):
    from rsobench.config import shipped_names
    from rsobench.dataset.spec import load_spec
    from rsobench.methods.registry import baseline_params

    from rsobench.methods.store import method_label

    probe = _run(_PROBE.format(site=str(installed)), tmp_path)
    assert probe.returncode == 0, probe.stderr
    found = json.loads(probe.stdout.strip().splitlines()[-1])
    site = installed.resolve()
    assert Path(found["rsobench"]).resolve().is_relative_to(site)
    spec_path = Path(found["spec_path"]).resolve()
    assert spec_path.is_relative_to(site) and spec_path.read_text() == (DATASETS / "iss-small.toml").read_text()
    checkout = load_spec(DATASETS / "iss-small.toml")
    assert found["spec"] == [checkout.name, checkout.description, checkout.sha256()]
    assert found["specs"] == shipped_names("datasets")
    assert found["baselines"] == shipped_names("baselines")
    assert found["params"] == baseline_params("gk-tikhonov")
    assert found["labels"] == [method_label("gk-tikhonov", {"iterations": 10}),
                               method_label("gk-tikhonov", {"iterations": 5})]
    assert found["labels"][0] == "gk-tikhonov"
