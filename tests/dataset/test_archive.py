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


def test_only_complete_blocks_are_packed_and_the_bytes_repeat(tiny_spec, tiny_copy, tmp_path):
    (tiny_copy / clean_relpath(3)).unlink()
    archive = archive_of(tiny_spec, tiny_copy)
    written = archive.pack(tiny_copy)
    assert written == ["clean-000008-000015.tar", "clean-000016-000023.tar", "clean-000024-000031.tar"]
    assert archive.frames() == 24
    assert archive.pack(tiny_copy) == []                    # nothing new: nothing written
    other = RenderArchive(tmp_path / "other", tiny_spec.dataset_id, tiny_spec.render_sha256(), range(32), block=8)
    other.pack(tiny_copy)
    for name in written:
        assert (other.folder / name).read_bytes() == (archive.folder / name).read_bytes()


def test_a_block_that_differs_from_its_index_is_refused(tiny_spec, tiny_copy):
    archive = archive_of(tiny_spec, tiny_copy)
    archive.pack(tiny_copy)
    block = archive.folder / "clean-000000-000007.tar"
    block.write_bytes(block.read_bytes()[:-512])
    (tiny_copy / clean_relpath(2)).unlink()
    with pytest.raises(DatasetError, match=r"clean-000000-000007\.tar: sha256 = '[0-9a-f]{64}', where .*index\.json "
                                           r"records"):
        archive_of(tiny_spec, tiny_copy).restore(tiny_copy)
    assert not (tiny_copy / clean_relpath(2)).exists()


def test_a_member_that_is_not_a_render_of_its_block_is_refused(tiny_spec, tiny_copy):
    archive = archive_of(tiny_spec, tiny_copy)
    archive.pack(tiny_copy)
    block = archive.folder / "clean-000000-000007.tar"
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
