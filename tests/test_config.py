"""The config loader: TOML to frozen dataclasses, shipped files, baselines, ``rsobench list``."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from rsobench.config import (BaselineConfig, build_dataclass, coerce, load_baseline, load_toml, shipped_dir,
                             shipped_file, shipped_names)
from rsobench.errors import SpecError

from conftest import DATASETS, REPO, spec_dict


@dataclass(frozen=True)
class Example:
    """A config with one field of each supported type."""

    name: str
    rate: float = 0.1
    epochs: int = 3
    shuffle: bool = True
    size: tuple[int, int] = (4, 4)
    layers: tuple[int, ...] = (8,)
    limit: float | None = None
    extra: dict = field(default_factory=dict)


def _error(call, *args, **kwargs) -> SpecError:
    with pytest.raises(SpecError) as info:
        call(*args, **kwargs)
    return info.value


def test_load_toml_errors_name_field_value_and_allowed(tmp_path):
    missing = tmp_path / "missing.toml"
    err = _error(load_toml, missing, "--config")
    assert (err.field, err.value) == ("--config", str(missing))
    assert "existing TOML file" in err.allowed
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    err = _error(load_toml, bad, "--config")
    assert (err.field, err.value) == ("--config", str(bad)) and "valid TOML" in err.allowed
    good = tmp_path / "good.toml"
    good.write_text('a = 1\n[b]\nc = "x"\n')
    assert load_toml(good, "--config") == {"a": 1, "b": {"c": "x"}}


def test_build_dataclass_checks_types_and_keys():
    config = build_dataclass(Example, "train", {"name": "a", "rate": 1, "size": [2, 3], "layers": [1, 2],
                                                "limit": 5, "extra": {"k": 1}})
    assert config == Example(name="a", rate=1.0, size=(2, 3), layers=(1, 2), limit=5.0, extra={"k": 1})
    assert isinstance(config.rate, float) and dataclasses.is_dataclass(config)
    err = _error(build_dataclass, Example, "train", {"name": "a", "epoch": 3})
    assert (err.field, err.value) == ("train.epoch", 3)
    assert "unknown key" in err.allowed and "[train]" in err.allowed and "epochs" in err.allowed
    err = _error(build_dataclass, Example, "", {"name": "a", "colour": "red"})
    assert err.field == "colour" and "allowed top-level keys" in err.allowed
    err = _error(build_dataclass, Example, "train", {})
    assert (err.field, err.value, err.allowed) == ("train.name", None, "required (str)")
    assert build_dataclass(Example, "train", {}, name="given").name == "given"
    err = _error(build_dataclass, Example, "train", {"name": "a", "rate": 1}, only=["name"])
    assert err.field == "train.rate" and "name" in err.allowed


@pytest.mark.parametrize("value, hint, allowed", [
    ("3", int, "an integer"),
    (True, int, "an integer"),
    (2.5, int, "an integer"),
    ("x", float, "a number"),
    (False, float, "a number"),
    (1, str, "a string"),
    (1, bool, "true or false"),
    ([1, 2, 3], tuple[int, int], "a list of 2 int values"),
    ([], tuple[float, ...], "a non-empty list of float values"),
    (3, dict, "a TOML table"),
])
def test_coerce_errors(value, hint, allowed):
    err = _error(coerce, "train.x", value, hint)
    assert (err.field, err.value, err.allowed) == ("train.x", value, allowed)
    assert str(err) == f"train.x = {value!r}: {allowed}"


def test_coerce_names_the_list_item():
    err = _error(coerce, "render.resolution", [240, "135"], tuple[int, int])
    assert (err.field, err.value) == ("render.resolution[1]", "135")
    assert coerce("x", 3, float | None) == 3.0
    with pytest.raises(TypeError):
        coerce("x", 1, set)


def test_orientation_steps_may_be_one_integer():
    from rsobench.dataset.spec import spec_from_dict

    data = spec_dict()
    data["orientations"]["steps"] = 3
    assert spec_from_dict(data).orientations.steps == (3, 3, 3)
    data["orientations"]["steps"] = True
    assert _error(spec_from_dict, data).field == "orientations.steps"


def test_shipped_names_and_files():
    specs = shipped_names("datasets")
    assert {"iss-tiny", "iss-small", "iss-paper", "iss-paper-random"} <= set(specs)
    assert specs == sorted(specs)
    assert {"none", "gk-tikhonov", "arnoldi-tikhonov", "hgmres"} <= set(shipped_names("baselines"))
    path = shipped_file("datasets", "iss-small")
    assert path.is_file() and path.read_text() == (DATASETS / "iss-small.toml").read_text()
    err = _error(shipped_file, "datasets", "iss-huge")
    assert err.value == "iss-huge" and "iss-small" in err.allowed
    assert _error(shipped_names, "models").field == "kind"


def test_checkout_reads_the_top_level_folders():
    # In a checkout (editable install) nothing is packaged: the top-level folders are read.
    assert not (REPO / "rsobench" / "_shipped").exists()
    assert Path(shipped_dir("datasets")) == REPO / "datasets"
    assert Path(shipped_dir("baselines")) == REPO / "baselines"


def test_load_baseline():
    gk = load_baseline("gk-tikhonov")
    assert isinstance(gk, BaselineConfig) and gk.method == "gk-tikhonov"
    assert gk.params == {"iterations": 10, "eta": 1.01, "fft_precision": "float32"}
    assert gk.description
    assert load_baseline("none").params == {}
    assert load_baseline(REPO / "baselines" / "hgmres.toml") == load_baseline("hgmres")
    with pytest.raises(dataclasses.FrozenInstanceError):
        gk.method = "other"
    err = _error(load_baseline, "gk-tikhonof")
    assert (err.field, err.value) == ("baseline", "gk-tikhonof") and "gk-tikhonov" in err.allowed


def test_load_baseline_rejects_unknown_keys_and_bad_values(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('method = "gk-tikhonov"\n[parms]\niterations = 5\n')
    err = _error(load_baseline, path)
    assert err.field == "parms" and "unknown key" in err.allowed and "params" in err.allowed
    path.write_text('method = "gk-tikhonov"\nparams = 5\n')
    err = _error(load_baseline, str(path))
    assert (err.field, err.value, err.allowed) == ("params", 5, "a TOML table")
    path.write_text('description = "no method"\n')
    err = _error(load_baseline, path)
    assert (err.field, err.allowed) == ("method", "required (str)")
    path.write_text('method = "mine"\n[params]\nk = [1, 2]\n')
    assert load_baseline(path) == BaselineConfig(method="mine", params={"k": [1, 2]})
    err = _error(load_baseline, tmp_path / "absent.toml")
    assert err.field == "baseline" and "baselines/" in err.allowed


def test_registry_baseline_params():
    from rsobench.methods.registry import baseline_params

    assert baseline_params("gk-tikhonov")["iterations"] == 10
    assert baseline_params("arnoldi-tikhonov")["iterations"] == 20
    assert baseline_params("none") == {}
    assert baseline_params("mypackage.methods:Mine") == {}


def test_find_spec_uses_shipped_specs(tmp_path, monkeypatch):
    from rsobench.dataset.spec import find_spec

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("RSOBENCH_SPECS", raising=False)
    assert find_spec("iss-small").read_text() == (DATASETS / "iss-small.toml").read_text()
    own = tmp_path / "specs"
    own.mkdir()
    (own / "iss-small.toml").write_text("# mine\n")
    (own / "mine.toml").write_text("# mine\n")
    monkeypatch.setenv("RSOBENCH_SPECS", str(own))
    assert find_spec("iss-small") == own / "iss-small.toml"   # $RSOBENCH_SPECS comes first
    err = _error(find_spec, "iss-huge")
    assert (err.field, err.value) == ("--spec", "iss-huge")
    assert "iss-small" in err.allowed and "iss-paper-random" in err.allowed and "mine" in err.allowed


def test_cli_list(capsys):
    from rsobench.cli import main
    from rsobench.dataset.spec import load_spec

    assert main(["list", "specs"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert set(shipped_names("datasets")) == set(lines)
    assert load_spec(DATASETS / "iss-small.toml").description in lines["iss-small"]
    assert main(["list", "methods"]) == 0
    rows = {line.split()[0]: line.split()[1:] for line in capsys.readouterr().out.splitlines()}
    assert rows["gk-tikhonov"] == ["recovery", "iterations=10", "eta=1.01", "fft_precision=float32"]
    assert rows["none"] == ["recovery"]


def test_format_param_reads_back_as_param():
    from rsobench.cli import format_param, parse_params

    values = {"a": 10, "b": 1.01, "c": "float32", "d": True, "e": "two words", "f": [1, 2.5], "g": 1e-5}
    assert parse_params([f"{k}={format_param(v)}" for k, v in values.items()]) == values
