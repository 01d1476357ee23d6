"""generate and evaluate on a real dask cluster started with dask's own command-line
tools (one scheduler, two worker processes on 127.0.0.1), surviving a worker killed
with SIGKILL mid-run: the results equal a LocalCluster run's, file for file."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pandas as pd
import pytest

from rsobench.bench.evaluate import evaluate
from rsobench.dataset.layout import load_manifest
from rsobench.files import sha256_file

from conftest import DATASETS

DASK = Path(sys.executable).with_name("dask")
DEADLINE_S = 240
# slow enough per image (~0.5 s) that a worker is killed while it restores
EVALUATE = ["gk-tikhonov", "--split", "train", "--param", "iterations=80", "--batch-size", "1"]


class Cluster:
    """A dask scheduler and worker processes, each in its own process group."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.scheduler_file = folder / "scheduler.json"
        self.workers: list[subprocess.Popen] = []
        self.started = 0
        self.scheduler = self._start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(self.scheduler_file)], "scheduler")
        self.address = json.loads(_wait_for(self.scheduler_file.read_text, "the scheduler file"))["address"]

    def _start(self, args: list[str], name: str) -> subprocess.Popen:
        log = open(self.folder / f"{name}.log", "w")
        return subprocess.Popen([str(DASK), *args], cwd=self.folder, start_new_session=True, stdout=log,
                                stderr=subprocess.STDOUT)

    def add_worker(self) -> subprocess.Popen:
        name = f"worker-{self.started}"          # names must be unique on a scheduler
        self.started += 1
        worker = self._start(["worker", self.address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
                              "--host", "127.0.0.1", "--name", name,
                              "--local-directory", str(self.folder / name)], name)
        self.workers.append(worker)
        return worker

    def wait_for_workers(self, n: int) -> None:
        from dask.distributed import Client

        with Client(self.address, timeout=30) as client:
            client.wait_for_workers(n, timeout=60)

    def close(self) -> None:
        for process in (*self.workers, self.scheduler):
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGKILL)
            process.wait()


def _wait_for(read, what: str, timeout: float = 60):
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            value = read()
            if value:
                return value
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    raise TimeoutError(f"no {what} within {timeout} s")


@contextmanager
def cluster_of_two(folder: Path):
    cluster = Cluster(folder)
    try:
        cluster.add_worker()
        cluster.add_worker()
        cluster.wait_for_workers(2)
        yield cluster
    finally:
        cluster.close()


def _kill_when(cluster: Cluster, process: subprocess.Popen, ready) -> None:
    """SIGKILL the first worker (and its nanny) once ``ready()`` holds, while ``process`` runs."""
    deadline = time.time() + DEADLINE_S
    while not ready() and process.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, "the run ended before the kill: nothing was tested"
    worker = cluster.workers.pop(0)
    os.killpg(worker.pid, signal.SIGKILL)
    worker.wait()


def _run(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "rsobench.cli", *args, "--no-progress"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(process: subprocess.Popen) -> str:
    stdout, stderr = process.communicate(timeout=DEADLINE_S)
    assert process.returncode == 0, stderr
    return stdout


def test_generate_and_evaluate_survive_a_killed_worker(tiny_dataset, tmp_path):
    out = tmp_path / "data"
    dataset = out / tiny_dataset.name
    shutil.copytree(tiny_dataset.parent / ".cache", out / ".cache")     # the star fields' ePSFs, built once
    with cluster_of_two(tmp_path) as cluster:
        run = _run(["generate", "--spec", str(DATASETS / "iss-tiny.toml"), "--out", str(out),
                    "--scheduler", cluster.address], tmp_path)
        _kill_when(cluster, run, lambda: len(list((dataset / "clean").glob("*.exr"))) >= 4)
        rendered_at_kill = len(list((dataset / "clean").glob("*.exr")))
        _finish(run)
        assert rendered_at_kill < 32, "the kill should land while frames are still rendered"
        # every file the same as the LocalCluster run's (the session's tiny dataset), and no others
        expected = load_manifest(tiny_dataset)["files"]
        assert load_manifest(dataset)["files"] == expected
        assert {sha256_file(dataset / rel) for rel in expected} == set(expected.values())
        on_disk = {p.relative_to(dataset).as_posix() for p in dataset.rglob("*") if p.is_file()}
        assert on_disk == set(expected) | {"manifest.json"}

        cluster.add_worker()
        cluster.wait_for_workers(2)
        results = tmp_path / "results"
        run = _run(["evaluate", *EVALUATE, "--dataset", str(dataset), "--out", str(results),
                    "--scheduler", cluster.address], tmp_path)
        _kill_when(cluster, run, lambda: len(list(results.rglob("partial-b1/batch-*.npz"))) >= 2)
        _finish(run)

    local = evaluate("gk-tikhonov", tiny_dataset, split="train", params={"iterations": 80}, batch_size=1,
                     workers=2, out=tmp_path / "local", progress=False)
    record = json.loads(next(results.rglob("recovery/*.json")).read_text())
    assert record["execution"]["recovery_ran_in"] == "scheduler"
    assert record["restored"]["images_sha256"] == local.record["restored"]["images_sha256"]
    samples = pd.read_parquet(next(results.rglob("recovery/*.parquet")))
    pd.testing.assert_frame_equal(samples.drop(columns="seconds"),
                                  pd.read_parquet(local.samples_path).drop(columns="seconds"))


def test_evaluate_rejects_a_bad_worker_count(tiny_dataset, tmp_path):
    from rsobench.errors import SpecError

    with pytest.raises(SpecError, match="--workers"):
        evaluate("none", tiny_dataset, out=tmp_path, workers=0, progress=False)
