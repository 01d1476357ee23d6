"""The stage engine on the shipped ``tiny`` study (a stage of each kind, for real): a study
whose cache is wiped reruns nothing and rewrites nothing of its board; a deleted record
reruns its stage alone, regenerating the missing dataset with the same hashes; ``--until``
starts no stage it cannot finish; Ctrl-C keeps the finished stages; bad input is one line
and exit 2, with nothing overwritten."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

import pandas as pd

from rsobench.cli import main
from rsobench.dataset.layout import files_sha256_by_part
from rsobench.errors import SpecError
from rsobench.study import engine
from rsobench.study.engine import Sitting, Stage, Study, parse_until, plan, run_study
from rsobench.study.studies import STUDIES, get_study


def _files(board: Path) -> dict[str, bytes]:
    return {p.relative_to(board).as_posix(): p.read_bytes() for p in sorted(board.rglob("*")) if p.is_file()}


def _sitting(board: Path, cache: Path, lines: list | None = None) -> Sitting:
    study = get_study("tiny")
    return Sitting(study, board, cache, study.seeds, "cpu", progress=False,
                   echo=(lines.append if lines is not None else lambda _: None))


def test_every_stage_leaves_its_outputs_and_the_tables_come_from_them(tiny_board):
    board, _, result = tiny_board

    assert {k.split("/")[0] for k in result.ran} == {"dataset", "train", "restore", "evaluate", "table", "report"}
    assert all(s.done for s in plan(get_study("tiny"), _sitting(board, Path("/nonexistent"))))
    pose = pd.read_csv(board / "iss-tiny-1.0.0-nominal-test-pose.csv")
    record = json.loads((board / "records/iss-tiny-1.0.0/nominal/test/pose/unet-cpu/resnet18-svd-cpu.json").read_text())
    row = pose[(pose.method == "resnet18-svd-cpu") & (pose.recovery == "unet-cpu")].iloc[0]
    assert row.angular_error == pytest.approx(record["metrics"]["angular_error"]["mean"])
    ledger = json.loads((board / "study.json").read_text())
    assert ledger["study"] == "tiny" and set(ledger["stages"]) == set(result.ran)
    assert "rsobench study run tiny" in (board / "STUDY.md").read_text()


def test_a_wiped_cache_reruns_nothing_and_a_deleted_record_reruns_its_stage_alone(tiny_board, tmp_path):
    board, cache, _ = tiny_board
    board = shutil.copytree(board, tmp_path / "board")
    before = _files(board)
    again = run_study(get_study("tiny"), _sitting(board, tmp_path / "empty-cache"))
    assert again.ran == [] and _files(board) == before                      # nothing rerun, nothing rewritten
    assert not (tmp_path / "empty-cache").exists()

    gone = "records/iss-tiny-1.0.0/nominal/test/recovery/gk-tikhonov.json"
    (board / gone).unlink()
    shutil.copytree(cache / "data" / ".cache", tmp_path / "new-cache" / "data" / ".cache")   # the star frames and ePSF
    lines: list[str] = []
    third = run_study(get_study("tiny"), _sitting(board, tmp_path / "new-cache", lines))
    assert third.ran == ["restore/iss-tiny-1.0.0/nominal/gk-tikhonov", "table/leaderboard", "report/study"]
    after = _files(board)
    others = [k for k in before if k.startswith("records/") and not k.startswith(gone[:-len(".json")])]
    assert [k for k in others if after[k] != before[k]] == []               # no other record rewritten
    assert any("not in the cache" in line for line in lines)                # the dataset, regenerated
    entry = json.loads((board / "study.json").read_text())["stages"]["restore/iss-tiny-1.0.0/nominal/gk-tikhonov"]
    regenerated = entry["facts"]["regenerated_seconds"]["iss-tiny-1.0.0"]
    assert regenerated > entry["seconds"] > 0             # the rendering is the sitting's time, not the restore's
    assert any("generating iss-tiny-1.0.0 again" in line for line in lines)
    card = json.loads((board / "datasets/iss-tiny-1.0.0.json").read_text())
    remade = engine.dataset_card(tmp_path / "new-cache" / "data" / "iss-tiny-1.0.0")
    assert remade["files_sha256"] == card["files_sha256"] and not any("warning" in line for line in lines)
    assert remade["parts_sha256"] == card["parts_sha256"] and engine.card_differences(card, remade) == []
    assert remade["files_sha256"] == engine.dataset_card(cache / "data" / "iss-tiny-1.0.0")["files_sha256"]


def test_a_card_says_in_which_part_a_regenerated_dataset_differs(tiny_dataset):
    card = engine.dataset_card(tiny_dataset)
    assert {"clean/train", "clean/test", "degraded/nominal/val", "psf", "index.parquet"} <= set(card["parts_sha256"])
    manifest = json.loads((tiny_dataset / "manifest.json").read_text())
    index = pd.read_parquet(tiny_dataset / "index.parquet")
    one_train_image = f"clean/{int(index[index.split == 'train'].sample_id.iloc[0]):06d}.exr"
    manifest["files"][one_train_image] = "0" * 64                        # one train render differs
    split_of = dict(zip(index.sample_id.tolist(), index.split.tolist()))
    other = {**card, "parts_sha256": files_sha256_by_part(manifest, split_of)}
    assert engine.card_differences(card, other) == ["clean/train"]
    assert engine.card_differences({k: v for k, v in card.items() if k != "parts_sha256"}, other) is None


def test_a_regenerated_dataset_unlike_the_card_is_named_and_gets_its_own_card(tiny_board, tmp_path):
    board, cache, _ = tiny_board
    board = shutil.copytree(board, tmp_path / "board")
    card_path = board / "datasets/iss-tiny-1.0.0.json"
    card = json.loads(card_path.read_text())
    card["files_sha256"] = "0" * 64                                       # as if rendered on another CPU
    card["parts_sha256"]["clean/train"] = "0" * 64
    card_path.write_text(json.dumps(card))
    (board / "records/iss-tiny-1.0.0/nominal/test/recovery/gk-tikhonov.json").unlink()
    shutil.copytree(cache / "data" / ".cache", tmp_path / "new-cache" / "data" / ".cache")
    lines: list[str] = []
    run_study(get_study("tiny"), _sitting(board, tmp_path / "new-cache", lines))
    warning = next(line for line in lines if "warning" in line)
    assert "differs from the board's card in clean/train " in warning
    made = engine.dataset_card(tmp_path / "new-cache" / "data" / "iss-tiny-1.0.0")
    own = board / f"datasets/iss-tiny-1.0.0-{made['files_sha256'][:12]}.json"
    assert json.loads(own.read_text()) == made and own.relative_to(board).as_posix() in warning
    assert json.loads(card_path.read_text()) == card                      # the card of the records before: kept
    record = json.loads((board / "records/iss-tiny-1.0.0/nominal/test/recovery/gk-tikhonov.json").read_text())
    assert record["dataset"]["files_sha256"] == made["files_sha256"]      # the record names the bytes it used


def test_until_starts_no_stage_it_cannot_finish(tmp_path, capsys):
    code = main(["study", "run", "tiny", "--board", str(tmp_path / "board"), "--cache", str(tmp_path / "cache"),
                 "--until", "1s", "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "stopping before dataset/iss-tiny-1.0.0" in out and "left: 14" in out
    assert not (tmp_path / "board").exists() and not (tmp_path / "cache").exists()


def test_a_preparation_made_earlier_in_the_sitting_is_not_counted_again(tmp_path, monkeypatch, capsys):
    """A stage that needs a dataset its round's first stage generates: once that stage has
    made it, the second is estimated without the generation (~1 h at the render rate here),
    so a deadline that leaves a minute starts it."""
    def make(sitting):
        (sitting.data / "toy-1.0.0").mkdir(parents=True)
        (sitting.data / "toy-1.0.0" / "manifest.json").write_text("{}")
        sitting.board.mkdir(parents=True, exist_ok=True)
        (sitting.board / "dataset.txt").write_text("made")

    def use(sitting):
        (sitting.board / "used.txt").write_text("used")

    stages = [Stage("dataset/toy", "dataset", "the dataset", ("dataset.txt",), make, 1, "frames", "degrade"),
              Stage("evaluate/toy", "evaluate", "a stage on it", ("used.txt",), use, 1, "images", "evaluate",
                    prepare=(("data:toy-1.0.0/manifest.json", 12_000, "render"),))]
    monkeypatch.setitem(STUDIES, "toy", Study("toy", "two stages", "unused", (0,), lambda sitting: stages))
    code = main(["study", "run", "toy", "--board", str(tmp_path / "board"), "--cache", str(tmp_path / "cache"),
                 "--until", "60s", "--no-progress"])
    out = capsys.readouterr().out
    assert code == 0 and "stopping before" not in out
    assert (tmp_path / "board" / "used.txt").read_text() == "used"


def _toy(calls: list, interrupt: set) -> Study:
    def stage(key: str) -> Stage:
        def run(sitting):
            calls.append(key)
            if key in interrupt:
                interrupt.discard(key)
                raise KeyboardInterrupt
            (sitting.board / f"{key}.txt").write_text(key)

        return Stage(key, "evaluate", f"stage {key}", (f"{key}.txt",), run)

    return Study("toy", "three stages", "unused", (0,), lambda sitting: [stage("a"), stage("b"), stage("c")])


def test_ctrl_c_exits_130_keeps_finished_stages_and_the_next_run_finishes(tmp_path, monkeypatch, capsys):
    calls: list[str] = []
    monkeypatch.setitem(STUDIES, "toy", _toy(calls, {"b"}))
    args = ["study", "run", "toy", "--board", str(tmp_path), "--cache", str(tmp_path / "cache")]
    tmp_path.mkdir(exist_ok=True)
    assert main(args) == 130
    assert calls == ["a", "b"] and (tmp_path / "a.txt").is_file() and not (tmp_path / "b.txt").exists()
    assert "interrupted during b" in capsys.readouterr().out
    assert main(args) == 0
    assert calls == ["a", "b", "b", "c"]                                    # a is not rerun


def test_the_ledger_keeps_each_sitting_that_ran_stages_and_which_sitting_ran_each(tmp_path, monkeypatch, capsys):
    from rsobench.bench.records import hardware

    calls: list[str] = []
    monkeypatch.setitem(STUDIES, "toy", _toy(calls, {"b"}))
    args = ["study", "run", "toy", "--board", str(tmp_path), "--cache", str(tmp_path / "cache")]
    assert main(args) == 130 and main(args) == 0 and main(args) == 0       # the third finds nothing to do
    ledger = json.loads((tmp_path / "study.json").read_text())
    assert [s["stages"] for s in ledger["sittings"]] == [1, 2]
    assert {k: e["sitting"] for k, e in ledger["stages"].items()} == {"a": 1, "b": 2, "c": 2}
    first, second = ledger["sittings"]
    assert first["started_utc"] <= first["ended_utc"] <= second["started_utc"] <= second["ended_utc"]
    assert second["stage_seconds"] == pytest.approx(ledger["stages"]["b"]["seconds"] + ledger["stages"]["c"]["seconds"],
                                                    abs=0.002)
    assert first["cpu"] == hardware()["cpu"] and first["cores"] == hardware()["cores"]
    table = engine.sittings_markdown(ledger["sittings"])
    assert len([line for line in table if line.startswith("| 1 ") or line.startswith("| 2 ")]) == 2
    assert table[-1].startswith("2 sittings")


def test_a_sitting_that_stops_names_the_checkpoints_pending_stages_restore_with(tmp_path, monkeypatch, capsys):
    def u(sitting):
        (sitting.board / "checkpoints/u").mkdir(parents=True)
        (sitting.board / "checkpoints/u/best.pt").write_bytes(b"weights")

    def p(sitting):
        if not calls:
            calls.append("p")
            raise KeyboardInterrupt
        (sitting.board / "p.txt").write_text("p")

    calls: list[str] = []
    stages = [Stage("u", "train", "a U-Net", ("checkpoints/u/best.pt",), u, needed_by=("p",)),
              Stage("p", "train", "a pose model on its restorations", ("p.txt",), p)]
    monkeypatch.setitem(STUDIES, "toy", Study("toy", "two stages", "unused", (0,), lambda sitting: stages))
    args = ["study", "run", "toy", "--board", str(tmp_path), "--cache", str(tmp_path / "cache")]
    assert main(args) == 130
    out = capsys.readouterr().out
    assert "commit them (git add -f)" in out and str(tmp_path / "checkpoints/u/best.pt") in out
    assert main(args) == 0 and "git add -f" not in capsys.readouterr().out
    sitting = Sitting(STUDIES["toy"], tmp_path, tmp_path / "cache", (0,))
    assert engine.checkpoints_to_keep(STUDIES["toy"], sitting) == []     # nothing left needs it


@pytest.mark.parametrize("argv, message", [
    (["study", "plan", "nope"], "study = 'nope': one of tiny"),
    (["study", "run", "tiny", "--until", "soon"], "--until = 'soon': a duration such as 2h30m"),
])
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert main(argv + ["--board", str(tmp_path / "b"), "--cache", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("damage, message", [
    (lambda text: text[:40], "not JSON"),
    (lambda text: text.replace(json.loads(text)["dataset"]["spec_sha256"], "0" * 64), "spec_sha256"),
])
def test_a_corrupt_or_foreign_record_is_named_and_nothing_is_overwritten(tiny_board, tmp_path, capsys, damage,
                                                                         message):
    board = shutil.copytree(tiny_board[0], tmp_path / "board")
    record = board / "records/iss-tiny-1.0.0/nominal/test/recovery/none.json"
    record.write_text(damage(record.read_text()))
    before = _files(board)
    assert main(["study", "run", "tiny", "--board", str(board), "--cache", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err.strip()
    assert str(record) in err and message in err and len(err.splitlines()) == 1
    assert _files(board) == before


def test_parse_until():
    assert parse_until("2h30m") == 9000 and parse_until("90m") == 5400 and parse_until("1.5h") == 5400
    assert parse_until("45s") == 45 and parse_until(None) is None
    for bad in ("", "h", "2x", "-1m"):
        with pytest.raises(SpecError, match="--until"):
            parse_until(bad)


def test_a_stage_whose_outputs_a_borrowed_board_holds_is_copied_not_run(tiny_board, tmp_path):
    board, _, _ = tiny_board
    lender = shutil.copytree(board, tmp_path / "lender")
    (lender / "records/iss-tiny-1.0.0/nominal/test/recovery/gk-tikhonov.json").unlink()   # this one must run
    study = get_study("tiny")
    lines: list[str] = []
    sitting = Sitting(study, tmp_path / "board", tmp_path / "cache", study.seeds, "cpu", progress=False,
                      echo=lines.append, borrows=(lender,))
    statuses = {s.stage.key: s for s in plan(study, sitting)}
    assert statuses["restore/iss-tiny-1.0.0/nominal/none"].source == lender
    assert statuses["restore/iss-tiny-1.0.0/nominal/gk-tikhonov"].source is None
    shutil.copytree(board.parent / "cache" / "data", tmp_path / "cache" / "data")   # the dataset, for the one run
    result = run_study(study, sitting)
    ledger = json.loads((tmp_path / "board" / "study.json").read_text())["stages"]
    ran = [k for k in result.ran if not ledger[k]["facts"].get("copied_from")]
    assert ran == ["restore/iss-tiny-1.0.0/nominal/gk-tikhonov", "table/leaderboard", "report/study"]
    copied = "records/iss-tiny-1.0.0/nominal/test/pose/unet-cpu/resnet18-svd-cpu.json"
    assert (tmp_path / "board" / copied).read_bytes() == (board / copied).read_bytes()
    assert "copied from" in (tmp_path / "board" / "STUDY.md").read_text()
    assert all(s.done for s in plan(study, sitting))


def test_a_stage_that_found_its_work_in_the_cache_is_left_out_of_the_rates(tiny_board, tmp_path):
    from rsobench.dataset.spec import find_spec, load_spec
    from rsobench.study.stages import dataset_stage

    _, cache, _ = tiny_board
    spec = load_spec(find_spec("iss-tiny"))
    study = Study("cards", "a dataset found in the cache", "unused", (0,),
                  lambda sitting: [dataset_stage(spec, needed_by=())])
    board = tmp_path / "board"
    run_study(study, Sitting(study, board, cache, (0,), "cpu", progress=False, echo=lambda _: None))
    entry = json.loads((board / "study.json").read_text())["stages"]["dataset/iss-tiny-1.0.0"]
    assert entry["facts"] == {"from_cache": True}
    assert engine.Ledger(board, "cards").rate("render") is None           # ~0 s for 32 frames is not a rate


def test_a_shared_preparation_is_estimated_once_and_kept_out_of_the_training_rate(tmp_path):
    from rsobench.bench.records import hardware

    restoring = ("restore/d/nominal/gk-unet-cpu/train+val", 1_000, "restore:gk-unet")

    def training(key: str, prepare=()) -> Stage:
        return Stage(key, "train", key, (f"{key}.txt",), lambda sitting: None, 100, "samples",
                     "train:resnet18-svd", prepare=prepare)

    first, second, plain = training("a", (restoring,)), training("b", (restoring,)), training("c")
    train_rate, restore_rate = engine.RATES["train:resnet18-svd"], engine.RATES["restore:gk-unet"]
    ledger = engine.Ledger(tmp_path, "toy")
    assert engine.estimates([first, second, plain], ledger) == pytest.approx(
        [100 * train_rate + 1_000 * restore_rate, 100 * train_rate, 100 * train_rate])
    assert engine.estimates([first, second], ledger, copied={"a"}) == pytest.approx(
        [0.0, 100 * train_rate + 1_000 * restore_rate])          # a copied stage restores nothing

    ledger.begin_sitting(hardware())
    ledger.finish(first, 50.0, None, {"prepare_seconds": 40.0})
    assert ledger.rate("train:resnet18-svd") == pytest.approx(0.1)        # 10 s of training for 100 samples
    assert engine.estimates([second], ledger) == pytest.approx([10.0])    # this sitting restored it
    later = engine.Ledger(tmp_path, "toy")                                # another sitting, maybe another cache
    assert engine.estimates([second], later) == pytest.approx([10.0 + 1_000 * restore_rate])


def test_a_preparation_whose_work_is_in_the_cache_is_left_out_of_the_estimate(tmp_path):
    from rsobench.dataset.spec import find_spec, load_spec
    from rsobench.study.stages import first_condition, renders, restore_stage, split_restoration

    spec, study = load_spec(find_spec("iss-tiny")), get_study("tiny")
    sitting = _sitting(tmp_path / "board", tmp_path / "cache")
    stage, ledger = restore_stage(spec, "gk-tikhonov"), engine.Ledger(tmp_path / "board", study.name)
    own = stage.units * engine.RATES["restore:gk-tikhonov"]
    generating = renders(spec) * engine.RATES["render"]
    assert engine.estimates([stage], ledger, cached=engine.cached_preparations([stage], sitting)) == pytest.approx(
        [own + generating])                                                     # a new machine renders it first
    manifest = sitting.data / spec.dataset_id / "manifest.json"
    manifest.parent.mkdir(parents=True)
    manifest.write_text("{}")
    assert engine.cached_preparations([stage], sitting) == {stage.prepare[0][0]}
    assert engine.estimates([stage], ledger, cached={stage.prepare[0][0]}) == pytest.approx([own])

    condition = first_condition(spec)
    train, val = split_restoration(spec, condition, "unet", {"checkpoint": "best.pt"})
    store = sitting.results / spec.dataset_id / condition
    for split, label in (("train", "unet-cpu-0123456789ab"), ("val", "unet-cpu-oracle-noise-0123456789ab")):
        (store / split / "restored" / label).mkdir(parents=True)
        (store / split / "restored" / label / "entry.json").write_text("{}")
    assert sitting.in_cache(train[0]) and not sitting.in_cache(val[0])       # another label's entry is not it
    assert not sitting.in_cache("restore/d/nominal/unet-cpu/train+val")       # a key of no known root


def test_tables_rebuilds_the_tables_from_the_records_alone_and_runs_nothing_else(tiny_board, tmp_path, capsys):
    board, _, _ = tiny_board
    board = shutil.copytree(board, tmp_path / "board")
    before = _files(board)
    tables = [k for k in before if "/" not in k and k.endswith((".md", ".csv")) and k != "STUDY.md"]
    assert tables
    for name in tables:
        (board / name).unlink()
    code = main(["study", "tables", "tiny", "--board", str(board), "--cache", str(tmp_path / "no-cache")])
    assert code == 0 and "2 table and report stages rebuilt" in capsys.readouterr().out
    after = _files(board)
    assert {k: after.get(k) for k in tables} == {k: before[k] for k in tables}     # the same tables, from records
    assert [k for k in before if k.startswith("records/") and after[k] != before[k]] == []
    assert not (tmp_path / "no-cache").exists()                                      # no cache was needed
    assert all(s.done for s in plan(get_study("tiny"), _sitting(board, tmp_path / "no-cache")))


def test_tables_leaves_a_table_whose_records_are_not_in_the_board_as_it_is(tmp_path, monkeypatch, capsys):
    """A table committed without its records (made before the engine) is not written over
    with an empty one by ``study tables``; a table with its records is rebuilt."""
    def table(name: str, inputs: tuple[str, ...]) -> Stage:
        def run(sitting):
            rows = [p for p in inputs if (sitting.board / p).is_file()]
            (sitting.board / f"{name}.md").write_text(f"{len(rows)} rows")

        return Stage(f"table/{name}", "table", f"table {name}", (f"{name}.md",), run, inputs=inputs)

    study = Study("toy", "two tables", "unused", (0,),
                  lambda sitting: [table("kept", ("records/a.json",)), table("rebuilt", ("records/b.json",))])
    monkeypatch.setitem(STUDIES, "toy", study)
    (tmp_path / "records").mkdir()
    (tmp_path / "records" / "b.json").write_text("{}")
    (tmp_path / "kept.md").write_text("the committed table")
    assert main(["study", "tables", "toy", "--board", str(tmp_path), "--cache", str(tmp_path / "cache")]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "kept.md").read_text() == "the committed table"
    assert "table kept: not rebuilt, its outputs left as they are (none of its 1 inputs is in" in out
    assert (tmp_path / "rebuilt.md").read_text() == "1 rows" and "1 table and report stages rebuilt" in out


def test_a_board_that_keeps_renders_packs_them_and_a_new_machine_restores_them(tiny_dataset, tmp_path):
    from dataclasses import replace

    from rsobench.dataset.spec import find_spec, load_spec
    from rsobench.study.stages import dataset_stage, restore_stage

    spec = load_spec(find_spec("iss-tiny"))
    keeping = replace(get_study("tiny"), render_archives=True)
    board, first_cache = tmp_path / "board", tmp_path / "cache"
    shutil.copytree(tiny_dataset, first_cache / "data" / tiny_dataset.name)      # made before the board kept renders
    first = Sitting(keeping, board, first_cache, (0,), "cpu", progress=False, echo=lambda _: None)
    first.dataset(spec)
    archive = board / engine.RENDERS / spec.dataset_id
    assert engine.archived_frames(archive) == 32 and first.render_archive(spec.dataset_id) == archive

    lines: list[str] = []
    new_cache = tmp_path / "new-cache"
    shutil.copytree(tiny_dataset.parent / ".cache", new_cache / "data" / ".cache")   # the star frames and ePSF
    second = Sitting(keeping, board, new_cache, (0,), "cpu", progress=False, echo=lines.append)
    stages = engine.without_archived_renders([dataset_stage(spec, ("x",)), restore_stage(spec, "gk-tikhonov")], second)
    assert stages[0].units == 0 and stages[1].prepare[0][1] == 0            # nothing left to render: estimated so
    folder = second.dataset(spec)
    assert any("32 of its renders from" in line for line in lines)
    assert engine.dataset_card(folder)["files_sha256"] == engine.dataset_card(tiny_dataset)["files_sha256"]

    borrower = replace(get_study("tiny"), name="borrower")
    third = Sitting(borrower, tmp_path / "other-board", tmp_path / "third-cache", (0,), "cpu", progress=False,
                    echo=lambda _: None, borrows=(board,))
    assert third.render_archive(spec.dataset_id) == archive            # the one archive of the dataset
    assert Sitting(borrower, tmp_path / "other-board", tmp_path / "c", (0,)).render_archive(spec.dataset_id) is None
    keeping_too = replace(keeping, name="keeper")
    assert Sitting(keeping_too, tmp_path / "kb", tmp_path / "c", (0,)).render_archive(spec.dataset_id) == \
        tmp_path / "kb" / engine.RENDERS / spec.dataset_id                 # none anywhere: its own
