"""The command line as a user meets it: exit codes, Ctrl-C, spec names, bad options."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np

import rsobench
from rsobench.dataset.exr import read_exr

from conftest import REPO


def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "rsobench.cli", *args], capture_output=True, text=True,
                          timeout=180, cwd=REPO, **kwargs)


def _one_line_error(run, *words) -> None:
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().count("\n") == 0 and "Traceback" not in run.stderr, run.stderr
    for word in words:
        assert word in run.stderr, run.stderr


def _interrupt_when(args: list[str], ready) -> subprocess.CompletedProcess:
    """Start the CLI, send Ctrl-C (SIGINT to its process group) once ``ready()`` holds.

    The child gets SIGINT's default disposition back: a job started in the background of a
    non-interactive shell (as a CI runner may start the tests) inherits SIGINT ignored, and
    Python then installs no KeyboardInterrupt handler.
    """
    proc = subprocess.Popen([sys.executable, "-m", "rsobench.cli", *args], cwd=REPO, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not ready() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    assert proc.poll() is None, "the run ended before Ctrl-C: nothing was tested"
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(args, proc.returncode, stdout, stderr)


def test_ctrl_c_during_generate_exits_130_with_nothing_half_written(tmp_path):
    clean = tmp_path / "iss-tiny-1.0.0" / "clean"
    run = _interrupt_when(["generate", "--spec", "iss-tiny", "--out", str(tmp_path), "--chunk-size", "2",
                           "--no-progress"], lambda: any(clean.glob("*.exr")))
    assert run.returncode == 130, run.stderr
    assert "interrupted" in run.stderr and "resume" in run.stderr
    assert not list(tmp_path.rglob("*.tmp")) and not (clean.parent / "manifest.json").exists()
    for path in clean.glob("*.exr"):
        read_exr(path)                    # whole files only


def test_ctrl_c_during_evaluate_exits_130_and_keeps_whole_batches(tiny_dataset, tmp_path):
    run = _interrupt_when(["evaluate", "gk-tikhonov", "--dataset", str(tiny_dataset), "--split", "train",
                           "--param", "iterations=80", "--batch-size", "1", "--out", str(tmp_path), "--no-progress"],
                          lambda: any(tmp_path.rglob("batch-*.npz")))
    assert run.returncode == 130, run.stderr
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.rglob("entry.json"))
    assert not list(tmp_path.rglob("recovery/*.json"))          # no record of a run that did not finish
    for path in tmp_path.rglob("batch-*.npz"):
        with np.load(path) as batch:
            assert batch["images"].shape == (1, 135, 240)


def test_spec_by_name_and_an_unknown_name(tiny_copy):
    done = _cli("generate", "--spec", "iss-tiny", "--out", str(tiny_copy.parent), "--no-progress")
    assert done.returncode == 0, done.stderr
    assert "0 rendered, 32 reused" in done.stdout          # the shipped spec, by name: the finished dataset
    _one_line_error(_cli("generate", "--spec", "iss-huge", "--out", str(tiny_copy.parent)),
                    "--spec", "'iss-huge'", "iss-tiny", "iss-small", "iss-paper")


def test_param_without_equals_and_an_empty_leaderboard(tiny_dataset, tmp_path):
    _one_line_error(_cli("evaluate", "none", "--dataset", str(tiny_dataset), "--param", "iterations",
                         "--out", str(tmp_path)), "--param", "'iterations'", "key=value")
    (tmp_path / "empty").mkdir()
    _one_line_error(_cli("leaderboard", "--results", str(tmp_path / "empty"), "--out", str(tmp_path / "board")),
                    "--results")
    assert not (tmp_path / "board").exists()


def test_version():
    run = _cli("--version")
    assert run.returncode == 0 and run.stdout.strip() == f"rsobench {rsobench.__version__}"


def test_reproduce_prints_its_plan_and_refuses_a_bad_grid(tmp_path, capsys):
    from rsobench.cli import main

    assert main(["reproduce", "--plan", "--grid", "12", "--seeds", "1", "--device", "cpu", "--cache",
                 str(tmp_path / "cache"), "--out", str(tmp_path / "board")]) == 0
    plan = capsys.readouterr().out
    assert "dataset iss-paper-random-grid12-1.1.0" in plan and "(the renders reused)" in plan
    assert "pending: " in plan and not (tmp_path / "cache").exists() and not (tmp_path / "board").exists()
    assert main(["reproduce", "--plan", "--grid", "1", "--cache", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == ("rsobench: error: --grid = 1: an integer from 2 to 360 (the paper's "
                                               "is 24)")
