"""The render archive: blocks of clean renders packed as they complete, restored on
another machine instead of rendered, checked before they are used."""

from __future__ import annotations

import io
import json
import shutil
import tarfile

import pytest

from rsobench.dataset.archive import INDEX, RenderArchive
from rsobench.dataset.generate import generate
from rsobench.dataset.layout import clean_relpath, load_manifest
from rsobench.dataset.verify import verify
from rsobench.errors import DatasetError
from rsobench.files import sha256_file


def archive_of(spec, folder, block=8):
    """The archive beside a copy of the tiny dataset (32 samples), in blocks of 8."""
    return RenderArchive(folder.parent / "archive", spec.dataset_id, spec.render_sha256(), range(32), block=block)


def test_generate_packs_as_it_renders_and_a_new_machine_restores_instead_of_rendering(tiny_spec, tiny_dataset,
                                                                                      tmp_path):
    archive = tmp_path / "archive"
    first = generate(tiny_spec, out=tmp_path / "a", workers=1, chunk_size=4, progress=False, archive=archive)
    index = json.loads((archive / INDEX).read_text())
    assert index["render_sha256"] == tiny_spec.render_sha256()
    assert sum(b["frames"] for b in index["blocks"].values()) == first.samples == 32
    assert load_manifest(first.folder)["files"] == load_manifest(tiny_dataset)["files"]

    again = generate(tiny_spec, out=tmp_path / "b", workers=1, progress=False, archive=archive)
    assert (again.rendered, again.restored) == (0, 32)
    assert load_manifest(again.folder)["files"] == load_manifest(tiny_dataset)["files"]
    assert verify(again.folder) == []


def test_a_block_is_packed_once_it_is_full_and_the_rest_once_every_render_is_there(tiny_spec, tiny_copy, tmp_path):
    kept = tmp_path / "kept.exr"
    (tiny_copy / clean_relpath(3)).rename(kept)
    archive = archive_of(tiny_spec, tiny_copy, block=10)
    assert archive.pack(tiny_copy) == ["clean-001.tar", "clean-002.tar", "clean-003.tar"]
    assert archive.frames() == 30 and 3 not in archive.archived()
    assert archive.pack(tiny_copy) == []                    # one waiting render: not a block, not the last
    assert archive.pack(tiny_copy, flush=True) == ["clean-004.tar"] and archive.frames() == 31   # a run that stops
    kept.rename(tiny_copy / clean_relpath(3))
    assert archive.pack(tiny_copy) == ["clean-005.tar"]
    assert archive.archived() == set(range(32))
    with tarfile.open(archive.folder / "clean-001.tar") as tar:
        assert tar.getnames() == [clean_relpath(i) for i in (0, 1, 2, 4, 5, 6, 7, 8, 9, 10)]
    for name, ids in (("clean-004.tar", [31]), ("clean-005.tar", [3])):
        with tarfile.open(archive.folder / name) as tar:
            assert tar.getnames() == [clean_relpath(i) for i in ids]
    twins = [RenderArchive(tmp_path / name, tiny_spec.dataset_id, tiny_spec.render_sha256(), range(32), block=10)
             for name in ("one", "two")]
    assert [twin.pack(tiny_copy) for twin in twins] == [[f"clean-00{n}.tar" for n in (1, 2, 3, 4)]] * 2
    one, two = ((twin.folder / "clean-002.tar").read_bytes() for twin in twins)
    assert one == two                                       # the same renders give the same bytes


def test_a_block_that_differs_from_its_index_is_refused(tiny_spec, tiny_copy):
    archive = archive_of(tiny_spec, tiny_copy)
    archive.pack(tiny_copy)
    block = archive.folder / "clean-001.tar"
    block.write_bytes(block.read_bytes()[:-512])
    (tiny_copy / clean_relpath(2)).unlink()
    with pytest.raises(DatasetError, match=r"clean-001\.tar: sha256 = '[0-9a-f]{64}', where .*index\.json "
                                           r"records"):
        archive_of(tiny_spec, tiny_copy).restore(tiny_copy)
    assert not (tiny_copy / clean_relpath(2)).exists()


def test_a_member_that_is_not_a_render_of_its_block_is_refused(tiny_spec, tiny_copy):
    archive = archive_of(tiny_spec, tiny_copy)
    archive.pack(tiny_copy)
    block = archive.folder / "clean-001.tar"
    with tarfile.open(block, "w") as tar:
        info = tarfile.TarInfo("../escape.exr")
        info.size = 4
        tar.addfile(info, io.BytesIO(b"evil"))
    index = json.loads((archive.folder / INDEX).read_text())
    index["blocks"][block.name]["sha256"] = sha256_file(block)
    (archive.folder / INDEX).write_text(json.dumps(index))
    (tiny_copy / clean_relpath(0)).unlink()
    with pytest.raises(DatasetError, match=r"member '\.\./escape\.exr' is not a render of this block"):
        archive_of(tiny_spec, tiny_copy).restore(tiny_copy)
    assert not (tiny_copy.parent / "escape.exr").exists()


def test_an_archive_of_other_renders_is_refused(tiny_spec, tiny_copy):
    archive_of(tiny_spec, tiny_copy).pack(tiny_copy)
    with pytest.raises(DatasetError, match=r"render_sha256 = '[0-9a-f]+' is the archive of other renders than "
                                           r"iss-other-1\.0\.0's \(0{64}\)"):
        RenderArchive(tiny_copy.parent / "archive", "iss-other-1.0.0", "0" * 64, range(32))


def test_restore_fills_only_what_is_missing(tiny_spec, tiny_copy, tmp_path):
    archive = archive_of(tiny_spec, tiny_copy)
    archive.pack(tiny_copy)
    target = tmp_path / "target"
    shutil.copytree(tiny_copy, target)
    for i in (1, 9, 30):
        (target / clean_relpath(i)).unlink()
    kept = (target / clean_relpath(0)).stat().st_mtime_ns
    assert archive.restore(target) == 3
    assert (target / clean_relpath(0)).stat().st_mtime_ns == kept
    for i in (1, 9, 30):
        assert (target / clean_relpath(i)).read_bytes() == (tiny_copy / clean_relpath(i)).read_bytes()


def test_a_run_stopped_by_ctrl_c_archives_what_it_rendered(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import DATASETS

    archive = tmp_path / "archive"
    cmd = [sys.executable, "-m", "rsobench.cli", "generate", "--spec", str(DATASETS / "iss-tiny.toml"),
           "--out", str(tmp_path / "data"), "--chunk-size", "2", "--no-progress", "--archive", str(archive)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    clean = tmp_path / "data" / "iss-tiny-1.0.0" / "clean"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(clean.glob("*.exr"))) < 4 and proc.poll() is None:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGINT)
    assert proc.wait(timeout=120) != 0
    done = {int(p.stem) for p in clean.glob("*.exr")}
    assert 0 < len(done) < 32, "the interrupt should land mid-run"
    index = json.loads((archive / INDEX).read_text())
    assert {i for b in index["blocks"].values() for i in b["ids"]} == done
