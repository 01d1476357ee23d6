"""A render archive: a dataset's clean renders in blocks that can be committed, so that a
new machine restores them in seconds instead of rendering them again for hours.

The renders are the one part of a dataset that is expensive to make (a ladder spec's
5,500 adaptive-sampled frames take 2-3.5 h on 2 cores) and cheap to keep (~2-6 KB a frame:
the object covers a few hundred to a few thousand pixels of a ZIP-compressed EXR). The
PSFs, the degradation, the index and the manifest follow from the spec and the renders in
minutes. A study whose datasets take longer to render than a sitting lasts keeps an archive
in its board (``renders/<dataset id>/``): the generator packs every :data:`BLOCK` renders
into a block as soon as they are made, and a generator on another machine restores what
the archive holds before it renders the rest.

An archive folder holds ``clean-<n>.tar`` (plain tar of ``clean/<sample id>.exr`` files,
with fixed metadata) and ``index.json``: the dataset id, its ``render_sha256`` (what the
renders depend on: only a spec with the same one restores from it), the block size and
each block's sample ids and sha256, checked before a block is restored.
"""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Iterable
from pathlib import Path

from ..errors import DatasetError
from ..files import atomic_write, sha256_file, write_json
from .layout import clean_relpath

BLOCK = 500                 # renders per tar: ~1-3 MB, committed as each fills
INDEX = "index.json"
SCHEMA = 1


class RenderArchive:
    """The render archive of one dataset in ``folder`` (made when the first block is packed).

    Parameters
    ----------
    folder : path
        The archive's folder, e.g. ``leaderboard/ladder-truth/renders/iss-ladder-low-1.1.0``.
    dataset_id, render_sha256 : str
        The dataset's id and :meth:`rsobench.dataset.spec.DatasetSpec.render_sha256`; an
        existing archive of other renders is refused.
    sample_ids : iterable of int
        Every sample id of the dataset.
    block : int
        Renders per tar (an existing archive keeps its own).
    """

    def __init__(self, folder: str | Path, dataset_id: str, render_sha256: str, sample_ids: Iterable[int],
                 block: int = BLOCK):
        self.folder = Path(folder)
        self.ids = sorted(int(i) for i in sample_ids)
        self.index = {"schema": SCHEMA, "dataset_id": dataset_id, "render_sha256": render_sha256, "block": block,
                      "blocks": {}}
        path = self.folder / INDEX
        if path.is_file():
            index = json.loads(path.read_text())
            if index.get("render_sha256") != render_sha256:
                raise DatasetError(f"{path}: render_sha256 = {index.get('render_sha256')!r} is the archive of other "
                                   f"renders than {dataset_id}'s ({render_sha256}); give another archive folder")
            self.index = index

    @property
    def block(self) -> int:
        return int(self.index["block"])

    def archived(self) -> set[int]:
        """The sample ids whose renders the archive holds."""
        return {i for entry in self.index["blocks"].values() for i in entry["ids"]}

    def pack(self, dataset: str | Path, flush: bool = False) -> list[str]:
        """Pack the renders in ``dataset`` that the archive lacks, :attr:`block` to a tar, in
        the order of their sample ids, as soon as that many are there (the rest once every
        render is, or at once with ``flush``: a run that stops keeps what it made); return the
        names of the tars written. The renders arrive in no fixed order (the cluster finishes
        chunks as it can), so a block is the next ``block`` of them, whatever their ids. Each
        tar and then the index are written to a temporary name and renamed: a killed run
        leaves the archive as it was."""
        dataset = Path(dataset)
        archived = self.archived()
        waiting = [i for i in self.ids if i not in archived]
        present = [i for i in waiting if (dataset / clean_relpath(i)).is_file()]
        written = []
        while len(present) >= self.block or (present and (flush or len(present) == len(waiting))):
            ids, present = present[:self.block], present[self.block:]
            waiting = [i for i in waiting if i not in set(ids)]
            name = f"clean-{len(self.index['blocks']) + 1:03d}.tar"
            atomic_write(self.folder / name, lambda tmp, ids=ids: _write_tar(tmp, dataset, ids))
            self.index["blocks"][name] = {"sha256": sha256_file(self.folder / name), "frames": len(ids), "ids": ids}
            write_json(self.folder / INDEX, self.index)
            written.append(name)
        return written

    def restore(self, dataset: str | Path) -> int:
        """Put every render the archive holds and ``dataset`` lacks into ``dataset`` (each
        tar checked against the sha256 in the index first); return the renders restored."""
        dataset = Path(dataset)
        restored = 0
        for name, entry in self.index["blocks"].items():
            ids = entry["ids"]
            if all((dataset / clean_relpath(i)).is_file() for i in ids):
                continue
            path = self.folder / name
            found = sha256_file(path) if path.is_file() else "missing"
            if found != entry["sha256"]:
                raise DatasetError(f"{path}: sha256 = {found!r}, where {self.folder / INDEX} records "
                                   f"{entry['sha256']!r}; restore the block from git, or delete it and its entry in "
                                   "the index to render those frames again")
            expected_names = {clean_relpath(i) for i in ids}
            with tarfile.open(path) as tar:
                for member in tar.getmembers():
                    if member.name not in expected_names or not member.isfile():
                        raise DatasetError(f"{path}: member {member.name!r} is not a render of this block "
                                           f"(clean/<sample id>.exr for the {len(ids)} sample ids of its entry in "
                                           f"{INDEX})")
                    target = dataset / member.name
                    if target.is_file():
                        continue
                    data = tar.extractfile(member).read()
                    atomic_write(target, lambda tmp, data=data: tmp.write_bytes(data))
                    restored += 1
        return restored

    def frames(self) -> int:
        """How many renders the archive holds."""
        return sum(int(b["frames"]) for b in self.index["blocks"].values())


def archived_frames(folder: str | Path) -> int:
    """How many renders the archive in ``folder`` holds (0 where there is none)."""
    path = Path(folder) / INDEX
    if not path.is_file():
        return 0
    return sum(int(b["frames"]) for b in json.loads(path.read_text())["blocks"].values())


def _write_tar(path: Path, dataset: Path, ids: list[int]) -> None:
    """A tar of the renders of ``ids`` with fixed metadata (owner, mode, time): the same
    renders give the same bytes."""
    with tarfile.open(path, "w", format=tarfile.USTAR_FORMAT) as tar:
        for i in ids:
            relative = clean_relpath(i)
            data = (dataset / relative).read_bytes()
            info = tarfile.TarInfo(relative)
            info.size, info.mode, info.mtime = len(data), 0o644, 0
            tar.addfile(info, io.BytesIO(data))
