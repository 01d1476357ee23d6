"""The stage engine: long studies run in sittings, resumed from their committed records.

A study (:class:`Study`) is a named list of stages (:class:`Stage`): make a dataset, train
a model, restore a split, score a method, build the tables, write a report. Each stage
names the files it leaves in the study's **board** folder (records with their per-image
results, the small checkpoints later stages need, tables): a stage is *done* when all of
them are there and pass their checks, never because a file in a cache exists. A table or
report stage is also pending when the files it is built from changed since it ran (or, in
a board written before the engine, when some of them are still to be made). The
shipped studies' boards are committed, so a new machine, or a work tree laid anew, knows
what is done from git alone.

Big intermediates (renders, restored-image stores, training checkpoints) live in a cache
outside the work tree (``--cache``, ``$RSOBENCH_CACHE``, default ``~/.cache/rsobench``). A
pending stage whose inputs are missing there regenerates them deterministically (the same
spec gives the same bytes) and says so; a done stage never reruns because they are gone.
The time spent generating a dataset again is the sitting's: the ledger keeps it as the
stage's ``regenerated_seconds`` fact, out of the stage's time and its kind's rate.
A stage that only makes inputs for later stages (a U-Net whose restorations the pose
models train on) counts as done when every stage that needs it is done.

:func:`run_study` runs the pending stages in order; ``until`` stops at a stage boundary
before a deadline (it starts no stage whose estimate says it cannot finish in time),
prints what is done and what is left, and returns. :func:`rebuild_tables` runs the table and report
stages alone, from the board's records. Estimates come from the measured rates
of finished stages of the same kind (``<board>/study.json``, written atomically after every
stage), else from 2-core figures. Ctrl-C keeps every finished stage; a training stopped
half way resumes from its ``last.pt`` in the cache.

A study may borrow from other studies' boards (:attr:`Study.borrows`): a pending stage whose
every output a borrowed board holds (the same record of the same dataset, method and
preset) is copied from there instead of run, so two studies that share stages (the main
leaderboard and the severity ladder's nominal rung) train each model once.

A committed output that is corrupt (not JSON, not a record) or foreign (another dataset
spec, method or preset than the stage declares) is an error that names the file: nothing
is overwritten.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from ..dataset.archive import archived_frames
from ..errors import DatasetError, SpecError
from ..files import canonical_sha256, copy_file, sha256_file, write_json

KINDS = ("dataset", "train", "restore", "evaluate", "table", "report")
LEDGER_FILE = "study.json"
CACHE_ENV = "RSOBENCH_CACHE"
DEFAULT_CACHE = Path("~/.cache/rsobench")
DATASET_CARDS = "datasets"
RENDERS = "renders"            # the board's render archives (Study.render_archives)
# Seconds per unit on 2 CPU cores of the development machine, for estimates until the
# board holds measured rates: frames of `generate` at 64 spp (bench_generate: 4.04
# frames/s) and their degradation; images of each recovery method on iss-small's test
# split (leaderboard/iss-small/*-recovery.md); training samples (~55 s per 800 U-Net images and ~12 s
# per 800 pose images an epoch, validation included); images scored. The adaptive samplings of the
# shipped specs: bench_render_noise on 6 test rotations of each (another adaptive sampling, until
# measured, takes the 64-spp figure).
RATES = {"render": 0.30, "render:adaptive:1024:0.007:64": 0.75, "render:adaptive:8192:0.003:64": 1.7,
         "degrade": 0.03, "restore:none": 0.0005, "restore:clean": 0.0005,
         "restore:arnoldi-tikhonov": 0.037, "restore:hgmres": 0.037, "restore:gk-tikhonov": 0.015,
         "restore:unet": 0.045, "restore:gk-unet": 0.052, "train:unet": 0.075, "train:gk-unet": 0.075,
         "train:resnet18-svd": 0.015, "train:resnet50-svd": 0.06, "evaluate": 0.005, "table": 10.0,
         "report": 10.0}
_UNTIL = re.compile(r"^(?:(\d+(?:\.\d+)?)h)?(?:(\d+(?:\.\d+)?)m(?:in)?)?(?:(\d+(?:\.\d+)?)s)?$")


@dataclass(frozen=True)
class Stage:
    """One unit of a study.

    Parameters
    ----------
    key : str
        Unique within the study (``train/unet/seed0``); the ledger's key.
    kind : {"dataset", "train", "restore", "evaluate", "table", "report"}
    what : str
        One line for the plan.
    outputs : tuple of str
        Files, relative to the board, that ``run`` leaves there: the stage is done when all
        are present and valid.
    run : callable
        ``run(sitting)``: does the work and writes ``outputs`` into ``sitting.board``; it may
        return a dict of facts about the run (a training's epochs), kept in the ledger.
    units, unit, rate : int, str, str
        Its size (``units`` of ``unit``), and the rate its estimate uses (seconds per unit,
        measured on finished stages of that rate, else :data:`RATES`).
    expect : dict, optional
        Per output (a record or a checkpoint), what it must be of: ``spec_sha256`` (its
        dataset's spec), ``method``, ``preset``. A committed file of anything else is an
        error, never overwritten.
    inputs : tuple of str
        Board files the stage is built from (tables, reports): it is pending again when
        their contents changed since it ran.
    needed_by : tuple of str
        For a stage that makes inputs of later stages only: their keys. It counts as done
        when all of them are done.
    prepare : tuple of (str, int, str)
        Work on its inputs that the stage does first where the cache lacks it: each a (key,
        units, rate), e.g. generating its dataset again, or a training's restoring of its
        train and val splits. The key ``data:<glob>`` or ``results:<glob>`` names what the
        work leaves under :attr:`Sitting.data` or :attr:`Sitting.results`
        (:meth:`Sitting.in_cache`). An estimate counts each key once, and not where the
        cache holds it (:func:`estimates`); the measured seconds of it (the
        ``regenerated_seconds`` and ``prepare_seconds`` facts) are left out of the stage's
        own time and rate.
    """

    key: str
    kind: str
    what: str
    outputs: tuple[str, ...]
    run: Callable[["Sitting"], None]
    units: int = 1
    unit: str = "stage"
    rate: str = ""
    expect: dict | None = None
    inputs: tuple[str, ...] = ()
    needed_by: tuple[str, ...] = ()
    prepare: tuple[tuple[str, int, str], ...] = ()

    def __post_init__(self):
        if self.kind not in KINDS:
            raise SpecError(f"stage {self.key}: kind", self.kind, f"one of {', '.join(KINDS)}")
        if not self.outputs:
            raise SpecError(f"stage {self.key}: outputs", self.outputs, "at least one file in the board")
        if not self.rate:
            object.__setattr__(self, "rate", self.kind)


@dataclass(frozen=True)
class Study:
    """A named study: its stages, declared by ``stages(sitting)`` (they may depend on the
    seeds and the device), its default board and seeds, and a description. ``borrows``:
    the boards of other studies (paths as ``board`` gives them) whose outputs this study's
    stages may copy instead of running: a pending stage whose every output one of them holds,
    and passes its checks, is copied from there. ``render_archives``: the board keeps the
    clean renders of every dataset the study generates that no board of it (its own, those
    it borrows) keeps yet, in blocks committed as they fill (``renders/<dataset id>/``,
    :mod:`rsobench.dataset.archive`), for datasets that take longer to render than a sitting
    lasts; a sitting on a new machine restores them, and studies that borrow the board
    restore from it (and pack what they render into it)."""

    name: str
    description: str
    board: str
    seeds: tuple[int, ...]
    stages: Callable[["Sitting"], list[Stage]]
    borrows: tuple[str, ...] = ()
    render_archives: bool = False       # the board keeps a render archive of each dataset it generates


@dataclass
class Sitting:
    """Where one sitting of a study works: the board (committed outputs), the cache (big
    intermediates), the seeds and the device; helpers that stages call."""

    study: Study
    board: Path
    cache: Path
    seeds: tuple[int, ...]
    device: str = "auto"
    progress: bool = True
    echo: Callable[[str], None] = print
    borrows: tuple[Path, ...] = ()      # the boards the study may copy finished outputs from
    reused: bool = field(default=False, init=False)     # the running stage found its work done in the cache
                                                        # (its time is then left out of the rates)
    regenerated: dict = field(default_factory=dict, init=False)   # dataset id -> seconds the running stage spent
                                                                  # generating it again (out of its time)

    @property
    def data(self) -> Path:
        """Datasets (and the generator's star-frame and ePSF cache), shared by studies."""
        return self.cache / "data"

    @property
    def results(self) -> Path:
        """The study's working records and its restored-image store."""
        return self.cache / self.study.name / "results"

    @property
    def checkpoints(self) -> Path:
        """The study's training runs (``last.pt``, ``best.pt``, ``log.csv``)."""
        return self.cache / self.study.name / "checkpoints"

    def in_cache(self, key: str) -> bool:
        """Whether the work of a preparation (:attr:`Stage.prepare`) is in this sitting's
        cache: its key's glob matches under :attr:`data` (``data:``) or :attr:`results`
        (``results:``); False for a key of any other form."""
        root, sep, pattern = key.partition(":")
        base = {"data": self.data, "results": self.results}.get(root) if sep and pattern else None
        return base is not None and base.is_dir() and next(base.glob(pattern), None) is not None

    def render_archive(self, dataset_id: str) -> Path | None:
        """A dataset's render archive (``renders/<dataset id>``), restored from and packed
        into: the one in this board or a borrowed board that holds one (one archive a
        dataset, whichever study made it first), else this board's where the study keeps
        archives, else none."""
        found = (b / RENDERS / dataset_id for b in (self.board, *self.borrows))
        existing = next((a for a in found if archived_frames(a)), None)
        if existing is not None:
            return existing
        return self.board / RENDERS / dataset_id if self.study.render_archives else None

    def dataset(self, spec) -> Path:
        """The folder of ``spec``'s dataset in the cache, generated first where it is not
        there (it says so). A regenerated dataset is checked against the board's card of it
        (``datasets/<dataset_id>.json``, written by the dataset stage); one that differs gets
        a card of its own beside it (``datasets/<dataset_id>-<files sha256, 12 digits>.json``),
        so every version of the bytes that the board's records name has one. Where the study
        keeps a render archive of it, a dataset in the cache whose renders the archive lacks
        (made before, or elsewhere) has them packed first."""
        from ..dataset.generate import dataset_folder, generate
        from ..dataset.layout import load_manifest

        folder = dataset_folder(spec, self.data)
        archive = self.render_archive(spec.dataset_id)
        complete = (folder / "manifest.json").is_file()
        if complete and (archive is None or archived_frames(archive) >= load_manifest(folder)["counts"]["total"]):
            return folder
        if not complete:
            held = f", {archived_frames(archive):,} of its renders from {archive}" if archive else ""
            self.echo(f"    {spec.dataset_id} is not in the cache ({self.data}): generating it (the same spec gives "
                      f"the same bytes{held})")
        t0 = time.perf_counter()
        generate(spec, out=self.data, progress=self.progress, archive=archive)
        if complete:
            return folder
        self.regenerated[spec.dataset_id] = time.perf_counter() - t0
        card = self.board / DATASET_CARDS / f"{spec.dataset_id}.json"
        if card.is_file():
            expected, made = json.loads(card.read_text()), dataset_card(folder)
            if made["files_sha256"] != expected["files_sha256"]:
                parts = card_differences(expected, made)
                where = (f"in {', '.join(parts)}" if parts is not None else
                         "(the card, older than rsobench's hash of each part, cannot say where)")
                other = card.with_name(f"{spec.dataset_id}-{made['files_sha256'][:12]}.json")
                if not other.is_file():
                    write_json(other, made)
                self.echo(f"    warning: the regenerated {spec.dataset_id} differs from the board's card {where} "
                          f"(files sha256 {made['files_sha256'][:12]}, the card's {expected['files_sha256'][:12]}): "
                          f"another CPU may render differently. Records made from it say so (their dataset's "
                          f"files_sha256); its card is {other.relative_to(self.board)}")
        return folder

    def note_training(self, result) -> None:
        """Say where a training came from: trained now, resumed from the cache, or found
        finished there (a :class:`rsobench.learn.train.TrainResult`)."""
        if result.resumed_from == 0:
            how = f"trained {result.epochs} epochs (no run in the cache)"
        elif result.resumed_from >= result.epochs:
            how = "found finished in the cache"
            self.reused = True
        else:
            how = f"resumed from the cache at epoch {result.resumed_from} of {result.epochs}"
        self.echo(f"    {result.folder.name}: {how}")

    def publish_record(self, result, folder: str = "") -> None:
        """Copy an evaluation's record, its per-image results and examples from the cache's
        results folder (or its subfolder ``folder``) to the same place under
        ``<board>/records/`` (``<board>/records/<folder>/``)."""
        relative = Path(result.record_path).relative_to(self.results / folder)
        target = self.board / "records" / folder / relative
        examples = Path(result.record_path).with_name(f"{result.record['method']['label']}.examples.npz")
        for source, name in ((result.samples_path, Path(result.samples_path).name),
                             (examples, examples.name), (result.record_path, target.name)):
            if Path(source).is_file():
                copy_file(source, target.with_name(name))

    def publish_file(self, source: Path, relative: str) -> Path:
        """Copy a file of the cache into the board (atomically); its board path."""
        target = self.board / relative
        copy_file(source, target)
        return target


def dataset_card(folder: Path) -> dict:
    """What the board keeps of a dataset: its id, spec hash, split counts and facts
    (``splits``: duplicates, leakage), the sha256 of every file's hash (from its manifest)
    and of each part's (``parts_sha256``: the images by folder and split, the ePSFs, each
    other file), and the observation's facts that tables quote: range, elevation, airmass
    and object size (``geometry``) and per condition the built ePSF's FWHM, the spec's
    figure and how many FWHMs span the object (``conditions``)."""
    from ..dataset.layout import files_sha256, files_sha256_by_part, load_index
    from ..sim.units import airmass

    manifest = json.loads((folder / "manifest.json").read_text())
    index = load_index(folder)
    geo, scale = manifest["geometry"], manifest["camera"]["pixel_scale_arcsec"]
    render = manifest["spec"]["render"]
    span = float(geo["object_span_px"])
    conditions = {}
    for name, facts in manifest["conditions"].items():
        fwhm_px = facts["psf"].get("fwhm_px")
        conditions[name] = {"fwhm_px": fwhm_px, "fwhm_arcsec": fwhm_px * scale if fwhm_px else None,
                            "psf_fwhm_arcsec": manifest["spec"]["conditions"].get(name, {}).get("psf_fwhm_arcsec"),
                            "fwhms_across": span / fwhm_px if fwhm_px else None,
                            "kernel_px": facts["psf"].get("kernel_px")}
    return {"dataset_id": manifest["dataset_id"], "spec_sha256": manifest["spec_sha256"],
            "counts": manifest["counts"], "splits": manifest.get("splits"), "files_sha256": files_sha256(manifest),
            "parts_sha256": files_sha256_by_part(manifest, dict(zip(index.sample_id.tolist(), index.split.tolist()))),
            "geometry": {"time_utc": geo.get("time_utc"), "range_m": geo["range_m"],
                         "elevation_deg": geo["elevation_deg"], "airmass": airmass(geo["elevation_deg"]),
                         "phase_angle_deg": geo.get("phase_angle_deg"), "object_span_px": span,
                         "pixel_scale_arcsec": scale, "render_samples": render["samples"],
                         # adaptive sampling: its threshold and least samples (render_samples is then the most)
                         **({"render_adaptive_threshold": render["adaptive_threshold"],
                             "render_adaptive_min_samples": render.get("adaptive_min_samples", 0)}
                            if render.get("adaptive_threshold") else {})},
            "conditions": conditions}


def card_differences(expected: dict, made: dict) -> list[str] | None:
    """The parts (:func:`dataset_card`'s ``parts_sha256``) in which two cards of one
    dataset differ; None where ``expected`` is a card from before parts were kept."""
    if "parts_sha256" not in expected:
        return None
    ours, theirs = made["parts_sha256"], expected["parts_sha256"]
    return [part for part in sorted(set(ours) | set(theirs)) if ours.get(part) != theirs.get(part)]


def cache_folder(cache: str | Path | None = None) -> Path:
    """``cache``, else ``$RSOBENCH_CACHE``, else ``~/.cache/rsobench`` (expanded)."""
    return Path(cache or os.environ.get(CACHE_ENV) or DEFAULT_CACHE).expanduser()


def parse_until(text: str | None) -> float | None:
    """Seconds of a duration such as ``2h30m``, ``90m``, ``45s`` or ``1.5h`` (None for None)."""
    if text is None:
        return None
    match = _UNTIL.match(str(text).strip())
    if not text or not match or not any(match.groups()):
        raise SpecError("--until", text, "a duration such as 2h30m, 90m, 1.5h or 45s")
    hours, minutes, seconds = (float(g) if g else 0.0 for g in match.groups())
    return hours * 3600 + minutes * 60 + seconds


class Ledger:
    """``<board>/study.json``: each finished stage's kind, size, measured seconds and, for
    tables and reports, the fingerprint of the files they were built from; and the
    sittings that ran them (when each began and ended, on what CPU, how many stages), so a
    report can say how many sittings and hours a study took."""

    def __init__(self, board: Path, study: str):
        self.path = board / LEDGER_FILE
        self.study = study
        self.entries: dict = {}
        self.sittings: list[dict] = []
        self._sitting: dict | None = None        # this sitting's entry, once a stage finished
        if self.path.is_file():
            try:
                data = json.loads(self.path.read_text())
                self.entries = data["stages"]
                self.sittings = list(data.get("sittings", []))
            except (ValueError, KeyError, TypeError):
                raise SpecError(str(self.path), "unreadable", "the study ledger rsobench writes (JSON with "
                                                              "'stages'); restore it from git") from None
            if data.get("study") != study:
                raise SpecError(str(self.path), data.get("study"), f"the ledger of study {study!r}: this board is "
                                                                   "another study's; choose another --board")

    def begin_sitting(self, machine: dict) -> None:
        """Start counting a sitting on ``machine`` (:func:`rsobench.bench.records.hardware`);
        it enters the ledger when its first stage finishes."""
        now = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self._sitting = {"started_utc": now, "ended_utc": now, "cpu": machine.get("cpu"),
                         "cpu_vector_units": machine.get("cpu_vector_units"), "cores": machine.get("cores"),
                         "stages": 0, "stage_seconds": 0.0}

    def finish(self, stage: Stage, seconds: float, inputs_sha256: str | None, facts: dict | None = None) -> None:
        now = datetime.now(timezone.utc).isoformat(timespec="seconds")
        self.entries[stage.key] = {"kind": stage.kind, "rate": stage.rate, "units": stage.units,
                                   "seconds": round(seconds, 3), "inputs_sha256": inputs_sha256, "facts": facts or {},
                                   "finished_utc": now}
        if stage.prepare and not (facts or {}).get("copied_from"):
            self.entries[stage.key]["prepared"] = [key for key, _, _ in stage.prepare]
        if self._sitting is not None:
            if not self._sitting["stages"]:
                self.sittings.append(self._sitting)
            self._sitting.update(ended_utc=now, stages=self._sitting["stages"] + 1,
                                 stage_seconds=round(self._sitting["stage_seconds"] + seconds, 3))
            self.entries[stage.key]["sitting"] = len(self.sittings)
        data = {"study": self.study, "stages": dict(sorted(self.entries.items()))}
        write_json(self.path, {**data, "sittings": self.sittings} if self.sittings else data)

    def rate(self, name: str) -> float | None:
        """Measured seconds per unit of the finished stages of rate ``name`` that did their
        work (not those that found it in the cache or copied it from a borrowed board),
        without the time they spent preparing their inputs (:attr:`Stage.prepare`)."""
        done = [e for e in self.entries.values() if e.get("rate") == name and e.get("units")
                and not (e.get("facts") or {}).get("from_cache") and not (e.get("facts") or {}).get("copied_from")]
        units = sum(e["units"] for e in done)
        seconds = sum(e["seconds"] - (e.get("facts") or {}).get("prepare_seconds", 0.0) for e in done)
        return seconds / units if units else None

    def prepared_now(self) -> set[str]:
        """The preparations (:attr:`Stage.prepare` keys) that stages of this sitting did:
        their work is in this machine's cache. An earlier sitting's may not be."""
        if self._sitting is None or not self._sitting["stages"]:
            return set()
        return {key for e in self.entries.values() if e.get("sitting") == len(self.sittings)
                for key in e.get("prepared", [])}


@dataclass
class Status:
    """A stage in a plan: done or pending, and why."""

    stage: Stage
    done: bool
    why: str = ""
    seconds: float | None = None        # measured, for a stage this board's ledger has
    source: Path | None = None          # a borrowed board that holds every output: copied from there


@dataclass
class StudyResult:
    """What a sitting did."""

    ran: list[str] = field(default_factory=list)
    done_before: list[str] = field(default_factory=list)
    left: list[str] = field(default_factory=list)
    stopped: bool = False               # at the --until deadline
    seconds: float = 0.0


def _check_output(board: Path, relative: str, expect: dict | None) -> None:
    """SpecError naming the file when a committed record or checkpoint is corrupt or of
    something other than ``expect``."""
    path = board / relative
    if relative.endswith(".json") and relative.startswith("records/"):
        try:
            record = json.loads(path.read_text())
        except (ValueError, UnicodeDecodeError):
            raise SpecError(str(path), "not JSON", "a record written by rsobench evaluate: restore it from git or "
                                                   "delete it to rerun its stage") from None
        if not isinstance(record, dict) or "record_schema_version" not in record:
            raise SpecError(str(path), "not a record", "a record written by rsobench evaluate (with "
                                                       "record_schema_version)")
        if expect:
            found = {"spec_sha256": record.get("dataset", {}).get("spec_sha256"),
                     "method": record.get("method", {}).get("name"),
                     "preset": record.get("method", {}).get("params", {}).get("preset")}
            _compare(path, found, expect)
    elif relative.endswith(".pt") and expect:
        from ..learn.checkpoint import load_checkpoint

        data = load_checkpoint(path, str(path), expect.get("method"))
        found = {"spec_sha256": (data.get("dataset") or {}).get("spec_sha256"), "method": data.get("method"),
                 "preset": (data.get("settings") or {}).get("preset")}
        _compare(path, found, expect)


def _compare(path: Path, found: dict, expect: dict) -> None:
    for key, value in expect.items():
        if key in found and value is not None and found[key] != value:
            raise SpecError(str(path), f"{key} {found[key]}", f"{key} {value}, as its stage declares (a foreign "
                                                               "file: restore it from git, or choose another --board)")


def without_archived_renders(stages: list[Stage], sitting: Sitting) -> list[Stage]:
    """The stages with the renders that a render archive holds taken out of their sizes
    (a dataset stage's, a preparation's that generates a dataset): restoring them takes
    seconds, so the estimates count only the frames still to render."""
    def left(dataset_id: str, units: int) -> int:
        archive = sitting.render_archive(dataset_id)
        return max(0, units - archived_frames(archive)) if archive is not None else units

    out = []
    for stage in stages:
        changes = {}
        if stage.kind == "dataset" and stage.rate.startswith("render"):
            changes["units"] = left(stage.key.removeprefix("dataset/"), stage.units)
        prepare = tuple((key, left(key[len("data:"):].split("/")[0], units) if key.startswith("data:") and
                         key.endswith("/manifest.json") and rate.startswith("render") else units, rate)
                        for key, units, rate in stage.prepare)
        if prepare != stage.prepare:
            changes["prepare"] = prepare
        out.append(replace(stage, **changes) if changes else stage)
    return out


def inputs_sha256(board: Path, stage: Stage) -> str | None:
    """The fingerprint of the board files a table or report stage is built from."""
    if not stage.inputs:
        return None
    return canonical_sha256({p: sha256_file(board / p) if (board / p).is_file() else None for p in stage.inputs})


def plan(study: Study, sitting: Sitting, stages: list[Stage] | None = None) -> list[Status]:
    """Every stage of the study with its status in ``sitting.board``."""
    stages = without_archived_renders(study.stages(sitting) if stages is None else stages, sitting)
    keys = [s.key for s in stages]
    if len(set(keys)) != len(keys):
        raise SpecError(f"study {study.name}", sorted(k for k in keys if keys.count(k) > 1)[0], "unique stage keys")
    ledger = Ledger(sitting.board, study.name)
    statuses: dict[str, Status] = {}
    for stage in stages:
        present = [o for o in stage.outputs if (sitting.board / o).is_file()]
        for relative in present:
            _check_output(sitting.board, relative, (stage.expect or {}).get(relative))
        entry = ledger.entries.get(stage.key)
        seconds = entry["seconds"] if entry else None
        if len(present) < len(stage.outputs):
            missing = next(o for o in stage.outputs if o not in present)
            statuses[stage.key] = Status(stage, False, f"no {missing}")
        elif stage.inputs and entry and entry.get("inputs_sha256") != inputs_sha256(sitting.board, stage):
            statuses[stage.key] = Status(stage, False, "its inputs changed", seconds)
        elif stage.inputs and not entry and not all((sitting.board / p).is_file() for p in stage.inputs):
            statuses[stage.key] = Status(stage, False, "built before some of its inputs")   # a board of the runners
        else:
            statuses[stage.key] = Status(stage, True, "", seconds)
    for stage in reversed(stages):        # inputs of later stages only: done when those are
        status = statuses[stage.key]
        if not status.done and stage.needed_by and all(statuses[k].done for k in stage.needed_by if k in statuses):
            status.done, status.why = True, "not needed: every stage that uses it is done"
    for status in statuses.values():
        if not status.done and not status.stage.inputs:
            status.source = _lender(sitting, status.stage)
            if status.source is not None:
                status.why = f"its outputs are in {status.source}: copied"
    return [statuses[k] for k in keys]


def _lender(sitting: Sitting, stage: Stage) -> Path | None:
    """The first borrowed board that holds every output of ``stage``, each passing its checks."""
    for board in sitting.borrows:
        if board.resolve() != sitting.board.resolve() and all((board / o).is_file() for o in stage.outputs):
            for relative in stage.outputs:
                _check_output(board, relative, (stage.expect or {}).get(relative))
            return board
    return None


def _copy_outputs(stage: Stage, source: Path, board: Path) -> None:
    """Copy a stage's outputs from a borrowed board, with each record's examples beside it."""
    for relative in stage.outputs:
        copy_file(source / relative, board / relative)
        if relative.startswith("records/") and relative.endswith(".json"):
            examples = (source / relative).with_name(Path(relative).stem + ".examples.npz")
            if examples.is_file():
                copy_file(examples, (board / relative).with_name(examples.name))


def estimate(stage: Stage, ledger: Ledger, copied: bool = False, prepared: set[str] | frozenset = frozenset()) -> float:
    """Seconds a stage should take: its units at the measured rate of its kind, else the
    2-core figure, plus its preparations not in ``prepared`` (0 for a stage ``copied``
    from a borrowed board)."""
    if copied:
        return 0.0
    own = stage.units * _rate(ledger, stage.rate, stage.kind)
    return own + sum(units * _rate(ledger, rate, rate) for key, units, rate in stage.prepare if key not in prepared)


def estimates(stages: list[Stage], ledger: Ledger, copied: set[str] | dict = frozenset(),
              cached: set[str] | frozenset = frozenset()) -> list[float]:
    """The estimates of stages that run in this order (:func:`estimate`), each preparation
    counted for the first of them that needs it, unless a stage of this sitting did it or
    its key is in ``cached`` (:func:`cached_preparations`; ``copied``: the keys of stages
    copied from a borrowed board)."""
    prepared, out = ledger.prepared_now() | set(cached), []
    for stage in stages:
        out.append(estimate(stage, ledger, stage.key in copied, prepared))
        if stage.key not in copied:
            prepared |= {key for key, _, _ in stage.prepare}
    return out


def cached_preparations(stages: list[Stage], sitting: Sitting) -> set[str]:
    """The keys of the ``stages``' preparations whose work ``sitting``'s cache holds."""
    return {key for stage in stages for key, _, _ in stage.prepare if sitting.in_cache(key)}


def _rate(ledger: Ledger, name: str, kind: str) -> float:
    """Seconds per unit of rate ``name``: measured, else the 2-core figure."""
    rate = ledger.rate(name)
    if rate is None and name.startswith("render:") and name not in RATES:
        name = "render"
    return rate if rate is not None else RATES.get(name, RATES.get(kind, 1.0))


def duration(seconds: float | None) -> str:
    """``45 s``, ``12 min``, ``2.5 h``."""
    if seconds is None:
        return "?"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _vector_class(units: list[str] | None) -> str:
    """The widest of a CPU's vector units that changes what rsobench computes."""
    units = units or []
    for unit, name in (("avx512_bf16", "AVX-512 BF16"), ("avx512f", "AVX-512"), ("avx2", "AVX2")):
        if unit in units:
            return name
    return "unknown vector units" if not units else units[-1]


def sittings_markdown(sittings: list[dict]) -> list[str]:
    """The ledger's sittings as a Markdown table (began, ended, hours, CPU, stages run and
    their measured time), then the total; empty for a ledger that predates them."""
    if not sittings:
        return []
    lines = ["| Sitting | Began (UTC) | Ended (UTC) | Hours | CPU | Stages | Stage time |",
             "|---|---|---|---|---|---|---|"]
    hours = 0.0
    for n, s in enumerate(sittings, 1):
        began, ended = (datetime.fromisoformat(s[k]) for k in ("started_utc", "ended_utc"))
        span = (ended - began).total_seconds() / 3600
        hours += span
        cpu = f"{s.get('cpu') or '?'}, {_vector_class(s.get('cpu_vector_units'))}, {s.get('cores') or '?'} cores"
        lines.append(f"| {n} | {s['started_utc'][:16].replace('T', ' ')} | {s['ended_utc'][:16].replace('T', ' ')} "
                     f"| {span:.2f} | {cpu} | {s['stages']} | {duration(s['stage_seconds'])} |")
    count = f"{len(sittings)} sitting{'s' if len(sittings) > 1 else ''}"
    return [*lines, "", f"{count}, {hours:.1f} h from each one's start to its last finished stage (a dataset that "
                        "a sitting rendered again counts in its hours, not in a stage's time)."]


def plan_text(study: Study, sitting: Sitting, statuses: list[Status]) -> str:
    """The plan as the CLI prints it: one line per stage, then what is left."""
    ledger = Ledger(sitting.board, study.name)
    todo = [s for s in statuses if not s.done]
    lines = [f"study {study.name}: {study.description}",
             f"  board {sitting.board}; cache {sitting.cache}; seeds {' '.join(map(str, sitting.seeds))}; "
             f"device {sitting.device}; {len(statuses) - len(todo)} of {len(statuses)} stages done"]
    width = max((len(s.stage.what) for s in statuses), default=10)
    pending = [s.stage for s in todo]
    expected = dict(zip((s.key for s in pending), estimates(pending, ledger, {s.stage.key for s in todo if s.source},
                                                            cached_preparations(pending, sitting))))
    for s in statuses:
        if s.done:
            state = f"done ({s.why})" if s.why else "done" + (f" in {duration(s.seconds)}" if s.seconds else "")
        else:
            state = f"pending ({s.why}), ~{duration(expected[s.stage.key])}"
        lines.append(f"  {s.stage.kind:8s} {s.stage.what:{width}s} {s.stage.units:>9,} {s.stage.unit:8s} {state}")
    left = sum(expected.values())
    lines.append(f"  pending: {len(todo)} stages, ~{duration(left)} on this machine (measured rates of finished "
                 "stages, else 2-core figures)")
    return "\n".join(lines)


def rebuild_tables(study: Study, sitting: Sitting) -> StudyResult:
    """Rebuild the study's table and report stages from the records in its board, running
    nothing else: after an upgrade changed what the tables show, or to see a study's tables
    before it finishes (rows whose records are missing are left out). A stage none of whose
    inputs is in the board (a table committed without its records) is kept as it is, not
    written over with an empty one. Needs no cache."""
    start = time.perf_counter()
    result = StudyResult()
    ledger = Ledger(sitting.board, study.name)
    for stage in (s for s in study.stages(sitting) if s.inputs):
        if not any((sitting.board / relative).is_file() for relative in stage.inputs):
            sitting.echo(f"{stage.kind}: {stage.what}: not rebuilt, its outputs left as they are (none of its "
                         f"{len(stage.inputs)} inputs is in {sitting.board})")
            continue
        sitting.echo(f"{stage.kind}: {stage.what}")
        t0 = time.perf_counter()
        stage.run(sitting)
        ledger.finish(stage, time.perf_counter() - t0, inputs_sha256(sitting.board, stage))
        result.ran.append(stage.key)
    result.seconds = time.perf_counter() - start
    sitting.echo(f"study {study.name}: {len(result.ran)} table and report stages rebuilt in "
                 f"{duration(result.seconds)}; board {sitting.board}")
    return result


def checkpoints_to_keep(study: Study, sitting: Sitting) -> list[str]:
    """Checkpoints in the board (``checkpoints/...``) that pending stages still need.

    They are git-ignored; a work tree laid anew without them retrains them, and a retrained
    U-Net is another network (training is not bit-reproducible across CPUs), so the stages
    still to come would see another one than the records already made. A sitting that ends
    here names them, to be committed with ``git add -f``.
    """
    statuses = {s.stage.key: s for s in plan(study, sitting)}
    keep = []
    for status in statuses.values():
        stage = status.stage
        if any(k in statuses and not statuses[k].done for k in stage.needed_by):
            keep += [o for o in stage.outputs if o.startswith("checkpoints/") and (sitting.board / o).is_file()]
    return keep


def _say_what_to_keep(study: Study, sitting: Sitting) -> None:
    keep = checkpoints_to_keep(study, sitting)
    if keep:
        sitting.echo("  pending stages restore with these checkpoints: commit them (git add -f) unless they are, or a "
                     "new machine trains them again and the rest of the study sees other networks:")
        for relative in keep:
            sitting.echo(f"    {sitting.board / relative}")


def run_study(study: Study, sitting: Sitting, until: float | None = None) -> StudyResult:
    """Run the study's pending stages in order (see the module docstring).

    Parameters
    ----------
    study, sitting : Study, Sitting
    until : float, optional
        Seconds from now: start no stage whose estimate would end past them.

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C, after saying which stage was stopped (finished stages are kept).
    """
    from ..bench.records import hardware

    start = time.perf_counter()
    deadline = None if until is None else start + until
    result = StudyResult()
    statuses = plan(study, sitting)
    result.done_before = [s.stage.key for s in statuses if s.done]
    sitting.echo(plan_text(study, sitting, statuses))
    ledger = Ledger(sitting.board, study.name)
    ledger.begin_sitting(hardware())
    while True:
        todo = [s.stage for s in statuses if not s.done]
        sources = {s.stage.key: s.source for s in statuses if s.source is not None}
        if not todo:
            break
        again = [s.key for s in todo if s.key in result.ran and not s.inputs]
        if again:
            raise RuntimeError(f"study {study.name}: stage {again[0]} ran but is pending again")
        for i, stage in enumerate(todo, 1):
            if stage.inputs and i > 1:        # a table or report: first the stages the finished ones made possible
                known = {s.key for s in todo}
                if any(not s.done and s.stage.key not in known for s in plan(study, sitting)):
                    break
            # what the cache holds now: a stage of this round (a dataset stage) may have made a
            # later one's preparation
            ahead = estimates(todo[i - 1:], ledger, sources, cached_preparations(todo[i - 1:], sitting))
            expected, left = ahead[0], sum(ahead)
            if deadline is not None and time.perf_counter() + expected > deadline:
                result.stopped = True
                result.left = [s.key for s in todo[i - 1:]]
                sitting.echo(f"stopping before {stage.key} (~{duration(expected)}): the deadline is in "
                             f"{duration(max(deadline - time.perf_counter(), 0))}. Done: "
                             f"{len(result.done_before) + len(result.ran)} stages; left: {len(result.left)} "
                             f"(~{duration(left)}). Run the same command again to go on.")
                for rest, seconds in zip(todo[i - 1:], ahead):
                    sitting.echo(f"  left: {rest.kind:8s} {rest.what} (~{duration(seconds)})")
                _say_what_to_keep(study, sitting)
                result.seconds = time.perf_counter() - start
                return result
            sitting.echo(f"[{i}/{len(todo)}] {stage.kind}: {stage.what} (~{duration(expected)}; "
                         f"~{duration(left)} left)")
            t0 = time.perf_counter()
            sitting.reused, sitting.regenerated = False, {}
            try:
                if stage.key in sources:
                    _copy_outputs(stage, sources[stage.key], sitting.board)
                    facts = {"copied_from": str(sources[stage.key])}
                    sitting.echo(f"    copied from {sources[stage.key]}")
                else:
                    facts = stage.run(sitting)
                    if sitting.reused:
                        facts = {**(facts if isinstance(facts, dict) else {}), "from_cache": True}
            except KeyboardInterrupt:
                sitting.echo(f"interrupted during {stage.key}: {len(result.ran)} stages finished in this sitting "
                             "are kept; run the same command again to finish it")
                _say_what_to_keep(study, sitting)
                raise
            seconds = time.perf_counter() - t0
            regenerated = {} if stage.kind == "dataset" else dict(sitting.regenerated)
            if regenerated:          # a dataset this machine's cache lacked: the sitting's time, not the stage's
                seconds -= sum(regenerated.values())
                facts = {**(facts if isinstance(facts, dict) else {}),
                         "regenerated_seconds": {k: round(v, 3) for k, v in regenerated.items()}}
            missing = [o for o in stage.outputs if not (sitting.board / o).is_file()]
            if missing:
                raise DatasetError(f"study {study.name}: stage {stage.key} finished without writing "
                                   f"{sitting.board / missing[0]}")
            ledger.finish(stage, seconds, inputs_sha256(sitting.board, stage), facts if isinstance(facts, dict) else None)
            result.ran.append(stage.key)
            sitting.echo(f"    done in {duration(seconds)}" + (f" (and {duration(sum(regenerated.values()))} "
                         f"generating {', '.join(regenerated)} again)" if regenerated else ""))
        statuses = plan(study, sitting)       # stages the finished ones made possible
    result.seconds = time.perf_counter() - start
    sitting.echo(f"study {study.name}: {len(result.ran)} stages run, {len(result.done_before)} done before, in "
                 f"{duration(result.seconds)}; board {sitting.board}")
    return result
