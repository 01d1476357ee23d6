"""The leaderboard site: every committed board as a static, self-contained web site.

``rsobench site --results leaderboard --out site`` (``make site``) reads the boards under
``results`` (the folder itself and each subfolder with a ``records/`` folder: the main
leaderboard, the ladder, the transfer table, the recipe, the paper) and writes, from their
committed files alone:

- ``index.html``: every board with its description, dataset cards and tables;
- ``<board>/index.html``: the board's tables (each sortable by any column: click a
  header), learned rows as mean ± the std over seeds, the clean oracle's rows shaded and
  unranked, submitted rows marked, each row linked to its entries; its figures; its
  ``STUDY.md`` and ``REPORT.md`` (the paper's findings) rendered;
- ``<board>/entries/<entry>.html``: one page per record: its provenance (dataset and spec
  hash, condition, split, method, preset and settings, seed, training budget, the
  recovery it ran on, rsobench version and git commit, hardware, time), its metrics, a
  figure of its per-image errors (and, for recovery, the record's examples) and its
  per-image results to download (Parquet);
- ``submit.html``: how to score your own predictions (``rsobench score``).

No server, network or CDN: one CSS file and one small script, relative links. The site is
written to a temporary folder and moved into place, so a failed build leaves the previous
site whole. It is built, not committed: it is derived from the committed records (~15 MB
with the per-image files), so ``make site`` or CI makes it.
"""

from __future__ import annotations

import html
import json
import math
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..errors import SpecError
from ..files import copy_file
from .leaderboard import is_oracle, row_label
from .score import SUBMITTED

CSS = """body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:.85em}th,td{border:1px solid #ccc;padding:.25em .5em}
th{background:#f0f0f0;cursor:pointer;user-select:none;position:sticky;top:0}th[aria-sort=ascending]::after{content:" \\25B2"}
th[aria-sort=descending]::after{content:" \\25BC"}tr.oracle td{background:#eee;color:#555;font-style:italic}
tr.submitted td:first-child::after{content:" (submitted)";color:#a50}img{max-width:100%;border:1px solid #ddd}
.note{color:#555;font-size:.9em}.card{background:#fafafa;border:1px solid #ddd;padding:.5em 1em;margin:1em 0}
nav a{margin-right:1em}pre{background:#f6f6f6;padding:.5em;overflow-x:auto}"""

SORT_JS = """document.querySelectorAll('table.sortable').forEach(function(table){
  table.querySelectorAll('th').forEach(function(th, column){
    th.addEventListener('click', function(){
      var body = table.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var ascending = th.getAttribute('aria-sort') !== 'ascending';
      table.querySelectorAll('th').forEach(function(other){ other.removeAttribute('aria-sort'); });
      th.setAttribute('aria-sort', ascending ? 'ascending' : 'descending');
      function key(row){ var cell = row.cells[column], v = cell.getAttribute('data-value');
        return v === null || v === '' ? null : (isNaN(Number(v)) ? v : Number(v)); }
      rows.sort(function(a, b){ var x = key(a), y = key(b);
        if (x === null) return 1; if (y === null) return -1;
        var c = (typeof x === 'number' && typeof y === 'number') ? x - y : String(x).localeCompare(String(y));
        return ascending ? c : -c; });
      rows.forEach(function(row){ body.appendChild(row); });
    });
  });
});"""


@dataclass
class Entry:
    """A record on the site: its board-relative path, the record, its page."""

    relative: str
    record: dict
    page: str

    @property
    def row_key(self) -> tuple:
        """What table row it belongs to: dataset, condition, split, task, row label, recovery."""
        r = self.record
        label = row_label(r) if r["task"] == "pose" else r["method"]["label"]
        recovery = (r.get("recovery") or {}).get("label", "") if r["task"] == "pose" else ""
        return r["dataset"]["dataset_id"], r["condition"], r["split"], r["task"], label, recovery


@dataclass
class Board:
    """A folder of records, tables and figures."""

    path: Path
    slug: str
    entries: list[Entry] = field(default_factory=list)

    @property
    def title(self) -> str:
        return "main leaderboard" if self.slug == "main" else self.slug


def _is_board(folder: Path) -> bool:
    return ((folder / "records").is_dir() or (folder / "STUDY.md").is_file() or (folder / "REPORT.md").is_file()
            or any(folder.glob("*.csv")))


def find_boards(results: Path) -> list[Board]:
    """``results`` and its subfolders that are boards (a ``records/`` folder, a ``STUDY.md``,
    a ``REPORT.md`` or a table), the main board first."""
    boards = [Board(results, "main")] if _is_board(results) else []
    for folder in sorted(p for p in results.rglob("*") if p.is_dir() and p != results and _is_board(p)):
        if {"records", "datasets", "checkpoints"} & set(folder.relative_to(results).parts):
            continue
        boards.append(Board(folder, folder.relative_to(results).as_posix().replace("/", "-")))
    return boards


def _e(text) -> str:
    return html.escape(str(text))


def _page(title: str, body: str, depth: int) -> str:
    up = "../" * depth
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{_e(title)} - rsobench</title>"
            f"<link rel=\"stylesheet\" href=\"{up}style.css\"></head><body>"
            f"<nav><a href=\"{up}index.html\">rsobench leaderboards</a><a href=\"{up}submit.html\">submit</a></nav>"
            f"<h1>{_e(title)}</h1>\n{body}\n<script src=\"{up}sort.js\"></script></body></html>\n")


def _markdown(text: str) -> str:
    import markdown

    return markdown.markdown(text, extensions=["tables", "fenced_code"])


def _number(value) -> str | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return repr(number) if math.isfinite(number) else None


def _format(value) -> str:
    if isinstance(value, float):
        if not math.isfinite(value):
            return ""
        return f"{value:.4g}" if abs(value) >= 1e-3 or value == 0 else f"{value:.3e}"
    return "" if value is None else str(value)


def table_html(frame: pd.DataFrame, links: dict[int, str] | None = None, oracle: set[int] | None = None,
               submitted: set[int] | None = None) -> str:
    """A sortable table: each cell carries its raw value (``data-value``) for sorting; a
    ``<metric>`` column beside ``<metric>_seed_std`` shows ``mean ± std``; rows in
    ``oracle`` are shaded and marked unranked, rows in ``submitted`` marked; ``links``
    (row -> href) link the first cell."""
    links, oracle, submitted = links or {}, oracle or set(), submitted or set()
    shown = [c for c in frame.columns if not c.endswith("_seed_std")]
    head = "".join(f"<th scope=\"col\">{_e(c)}</th>" for c in shown)
    rows = []
    for i, (_, row) in enumerate(frame.iterrows()):
        cells = []
        for j, column in enumerate(shown):
            value = row[column]
            text = _format(value)
            spread = f"{column}_seed_std"
            if spread in frame.columns and _number(row[spread]) is not None and text:
                text += f" ± {_format(float(row[spread]))}"
            if j == 0 and i in oracle:
                text += " (oracle, unranked)"
            if j == 0 and i in links:
                text = f"<a href=\"{_e(links[i])}\">{_e(text)}</a>"
            else:
                text = _e(text)
            number = _number(value)
            sort_value = number if number is not None else ("" if text == "" else str(value))
            cells.append(f"<td data-value=\"{_e(sort_value)}\">{text}</td>")
        classes = " ".join(c for c, members in (("oracle", oracle), ("submitted", submitted)) if i in members)
        rows.append(f"<tr{f' class={chr(34)}{classes}{chr(34)}' if classes else ''}>{''.join(cells)}</tr>")
    return (f"<table class=\"sortable\"><thead><tr>{head}</tr></thead><tbody>\n" + "\n".join(rows)
            + "\n</tbody></table>")


def _table_stem(board: Board, csv: Path) -> tuple | None:
    """(dataset_id, condition, split, task) of a leaderboard table file, from the board's
    records folders; None for other tables (ladder, transfer, curves)."""
    match = re.match(r"^(.*)-(test|val|train)-(pose|recovery)\.csv$", csv.name)
    if not match:
        return None
    head, split, task = match.groups()
    for entry in board.entries:
        r = entry.record
        if f"{r['dataset']['dataset_id']}-{r['condition']}" == head and r["split"] == split:
            return r["dataset"]["dataset_id"], r["condition"], split, task
    return None


def _row_links(board: Board, csv: Path, frame: pd.DataFrame) -> tuple[dict, set, set]:
    """Each row of a main pose or recovery table: the entry page of its (first) record, and
    whether it is an oracle or a submitted row."""
    stem = _table_stem(board, csv)
    links, oracle, submitted = {}, set(), set()
    if stem is None or "method" not in frame.columns:
        return links, oracle, submitted
    by_row: dict[tuple, list[Entry]] = {}
    for entry in board.entries:
        by_row.setdefault(entry.row_key, []).append(entry)
    for i, (_, row) in enumerate(frame.iterrows()):
        method = str(row["method"]).removesuffix(" (submitted)")
        recovery = str(row["recovery"]) if stem[3] == "pose" and "recovery" in frame.columns else ""
        matches = by_row.get((*stem, method, recovery), [])
        if matches:
            links[i] = f"entries/{sorted(matches, key=lambda e: e.page)[0].page}"
            if matches[0].record["method"].get("kind") == SUBMITTED:
                submitted.add(i)
            if stem[3] == "pose" and is_oracle(matches[0].record):
                oracle.add(i)
        elif str(row.get("oracle", "")).lower() == "true":
            oracle.add(i)
    return links, oracle, submitted


MAIN_TABLES = ("-ladder.csv", "-recovery.csv", "-pose.csv", "-transfer.csv", "-pose-recipe.csv")


def _table_order(csv: Path) -> tuple:
    """The main tables (ladder, recovery, pose, transfer, recipe) first, then the rest."""
    rank = next((i for i, end in enumerate(MAIN_TABLES) if csv.name.endswith(end)), len(MAIN_TABLES))
    return rank, csv.name


def _title_of(csv: Path) -> str:
    md = csv.with_suffix(".md")
    if md.is_file():
        for line in md.read_text().splitlines():
            if line.startswith("#"):
                return line.lstrip("#").strip()
    return csv.stem


def _provenance(record: dict) -> list[tuple[str, str]]:
    method, dataset = record["method"], record["dataset"]
    checkpoint = record.get("checkpoint") or {}
    params = method.get("params", {})
    rows = [("task", record["task"]), ("dataset", dataset["dataset_id"]), ("spec sha256", dataset["spec_sha256"]),
            ("files sha256", dataset.get("files_sha256", "- (a record from before rsobench kept it)")),
            ("condition", record["condition"]), ("split", record["split"]),
            ("method", f"{method.get('name', method['label'])} ({method['label']})"),
            ("settings", json.dumps({k: v for k, v in params.items() if k != "checkpoint"}, sort_keys=True)),
            ("seed", params.get("seed", (checkpoint.get("settings") or {}).get("seed", "-")))]
    if method.get("kind") == SUBMITTED:
        rows.append(("submitted file sha256", method.get("sha256", "-")))
    if checkpoint:
        rows.append(("checkpoint sha256", checkpoint.get("sha256", "-")))
        budget = checkpoint.get("budget") or {}
        if budget:
            rows.append(("training budget", ", ".join(f"{k} {v}" for k, v in sorted(budget.items()))))
        if checkpoint.get("dataset"):
            rows.append(("trained on", json.dumps(checkpoint["dataset"], sort_keys=True)))
    if record["task"] == "pose" and record.get("recovery"):
        rows.append(("input (recovery)", record["recovery"].get("label", "-")))
    rows += [("images", record.get("samples", "-")), ("failed", record.get("failed", "-")),
             ("rsobench version", record.get("rsobench_version", "-")), ("git commit", record.get("git_commit") or "-"),
             ("created (UTC)", record.get("created_utc", "-")),
             ("hardware", json.dumps(record.get("hardware", {}), sort_keys=True)),
             ("wall time (s)", _format(record.get("wall_seconds")))]
    return [(k, str(v)) for k, v in rows]


def _entry_figures(entry: Entry, source: Path, folder: Path, name: str) -> list[str]:
    """The entry's figures (PNG files written under ``folder``): its per-image errors, and
    the record's examples for recovery."""
    from ..figures import new_figure, save_figure, show_image

    samples = source.with_name(entry.record.get("results_file", ""))
    written = []
    if samples.is_file():
        frame = pd.read_parquet(samples)
        column = "angular_error" if entry.record["task"] == "pose" else "mse_footprint"
        if column in frame.columns:
            values = frame[column].to_numpy(float)
            values = values[np.isfinite(values)]
            fig = new_figure(5, 2.6)
            ax = fig.add_subplot(1, 1, 1)
            ax.hist(values, bins=40, color="#4477aa")
            ax.set_xlabel(column.replace("_", " ") + (" (rad)" if column == "angular_error" else ""))
            ax.set_ylabel("images")
            ax.set_title(f"{entry.record['method']['label']}: {len(values)} images", fontsize=8)
            fig.tight_layout()
            save_figure(fig, folder / f"{name}-errors.png", dpi=80)
            written.append(f"{name}-errors.png")
    examples = source.with_name(f"{entry.record['method']['label']}.examples.npz")
    if examples.is_file():
        with np.load(examples) as data:
            kinds = [k for k in ("degraded", "restored", "clean") if k in data.files]
            stacks = {k: data[k] for k in kinds}
            labels = [str(x) for x in data["keys"]] if "keys" in data.files else []
        count = min(len(v) for v in stacks.values()) if stacks else 0
        if count:
            fig = new_figure(2.4 * len(kinds), 1.6 * count)
            for row in range(count):
                for col, kind in enumerate(kinds):
                    title = f"{kind}" + (f" ({labels[row]})" if row < len(labels) and col == 0 else "")
                    show_image(fig.add_subplot(count, len(kinds), row * len(kinds) + col + 1), stacks[kind][row], title)
            save_figure(fig, folder / f"{name}-examples.png", dpi=80)
            written.append(f"{name}-examples.png")
    return written


def _entry_page(board: Board, entry: Entry, out: Path) -> None:
    folder = out / board.slug / "entries"
    name = entry.page.removesuffix(".html")
    source = board.path / entry.relative
    figures = _entry_figures(entry, source, folder, name)
    results = source.with_name(entry.record.get("results_file", ""))
    download = ""
    if results.is_file():
        copy_file(results, folder / f"{name}.parquet")
        download = f"<p><a href=\"{_e(name)}.parquet\" download>per-image results (Parquet)</a></p>"
    metrics = entry.record.get("metrics", {})
    metric_rows = "".join(f"<tr><td>{_e(k)}</td><td data-value=\"{_e(_number(v.get('mean')) or '')}\">"
                          f"{_e(_format(v.get('mean')))}</td><td>{_e(_format(v.get('median')))}</td>"
                          f"<td>{_e(_format(v.get('std')))}</td></tr>"
                          for k, v in metrics.items() if isinstance(v, dict))
    succeeded = entry.record.get("metrics_succeeded") or {}
    if entry.record.get("failed") and succeeded:
        metric_rows += "".join(f"<tr><td>{_e(k)} (the images that did not fail)</td>"
                               f"<td data-value=\"{_e(_number(v.get('mean')) or '')}\">{_e(_format(v.get('mean')))}</td>"
                               f"<td>{_e(_format(v.get('median')))}</td><td>{_e(_format(v.get('std')))}</td></tr>"
                               for k, v in succeeded.items() if isinstance(v, dict))
    body = [f"<p class=\"note\">Board <a href=\"../index.html\">{_e(board.title)}</a>; record "
            f"<code>{_e(entry.relative)}</code>.</p>", "<h2>Provenance</h2>",
            "<table class=\"sortable\"><thead><tr><th>field</th><th>value</th></tr></thead><tbody>"
            + "".join(f"<tr><td>{_e(k)}</td><td>{_e(v)}</td></tr>" for k, v in _provenance(entry.record))
            + "</tbody></table>", "<h2>Metrics</h2>",
            "<table class=\"sortable\"><thead><tr><th>metric</th><th>mean</th><th>median</th><th>std</th></tr>"
            f"</thead><tbody>{metric_rows}</tbody></table>", download, "<h2>Figures</h2>"]
    body += [f"<p><img src=\"{_e(f)}\" alt=\"{_e(f)}\"></p>" for f in figures] or ["<p>none</p>"]
    (folder / entry.page).write_text(_page(f"{entry.record['method']['label']} on {entry.record['dataset']['dataset_id']}"
                                           f"/{entry.record['condition']} ({entry.record['split']})", "\n".join(body), 2))


def _entries(board: Board) -> list[Entry]:
    entries = []
    records = board.path / "records"
    for path in sorted(records.rglob("*.json")) if records.is_dir() else []:
        try:
            record = json.loads(path.read_text())
        except ValueError:
            raise SpecError(str(path), "not JSON", "a record written by rsobench evaluate") from None
        if not isinstance(record, dict) or "record_schema_version" not in record:
            continue
        relative = path.relative_to(board.path).as_posix()
        slug = re.sub(r"[^a-zA-Z0-9._-]+", "-", relative.removeprefix("records/").removesuffix(".json"))
        entries.append(Entry(relative, record, f"{slug}.html"))
    return entries


def _cards_html(board: Board) -> str:
    cards = []
    for path in sorted((board.path / "datasets").glob("*.json")):
        card = json.loads(path.read_text())
        geo = card.get("geometry") or {}
        facts = [f"spec sha256 <code>{_e(card.get('spec_sha256', '')[:16])}</code>, files sha256 "
                 f"<code>{_e(card.get('files_sha256', '')[:12])}</code>",
                 "splits " + ", ".join(f"{k} {v}" for k, v in (card.get("counts") or {}).items())]
        if geo:
            facts.append(f"range {geo['range_m'] / 1e3:.0f} km, elevation {geo['elevation_deg']:.1f} deg, object "
                         f"~{geo['object_span_px']:.0f} px across")
        for name, c in (card.get("conditions") or {}).items():
            if c.get("fwhm_px"):
                facts.append(f"{_e(name)}: FWHM {c['fwhm_px']:.2f} px, {c['fwhms_across']:.1f} FWHMs across")
        cards.append(f"<div class=\"card\"><b>{_e(card.get('dataset_id', path.stem))}</b><br>" + "<br>".join(facts)
                     + "</div>")
    return "\n".join(cards)


def _board_page(board: Board, out: Path) -> list[str]:
    """The board's page and its entries; returns its tables' titles."""
    folder = out / board.slug
    (folder / "entries").mkdir(parents=True, exist_ok=True)
    body, titles = [f"<p class=\"note\">From <code>{_e(board.path.as_posix())}</code>: {len(board.entries)} "
                    "records.</p>", _cards_html(board)], []
    for name in ("REPORT.md", "STUDY.md"):
        if (board.path / name).is_file():
            body.append(f"<details{' open' if name == 'REPORT.md' else ''}><summary>{name}</summary>"
                        f"{_markdown((board.path / name).read_text())}</details>")
    for csv in sorted(board.path.glob("*.csv"), key=_table_order):
        frame = pd.read_csv(csv)
        links, oracle, submitted = _row_links(board, csv, frame)
        title = _title_of(csv)
        titles.append(title)
        body.append(f"<h2 id=\"{_e(csv.stem)}\">{_e(title)}</h2><p class=\"note\"><code>{_e(csv.name)}</code>: "
                    "click a header to sort</p>" + table_html(frame, links, oracle, submitted))
    figures = sorted(board.path.glob("*.png"))
    if figures:
        body.append("<h2>Figures</h2>")
    for png in figures:
        copy_file(png, folder / png.name)
        body.append(f"<figure><img src=\"{_e(png.name)}\" alt=\"{_e(png.stem)}\"><figcaption>{_e(png.stem)}"
                    "</figcaption></figure>")
    body.append("<h2>Entries</h2>")
    frame = pd.DataFrame([{"entry": e.record["method"]["label"], "task": e.record["task"],
                           "dataset": e.record["dataset"]["dataset_id"], "condition": e.record["condition"],
                           "split": e.record["split"], "input": (e.record.get("recovery") or {}).get("label", ""),
                           "mean": next(iter(v.get("mean") for v in e.record.get("metrics", {}).values()
                                             if isinstance(v, dict)), None)} for e in board.entries])
    if len(frame):
        body.append(table_html(frame, {i: f"entries/{e.page}" for i, e in enumerate(board.entries)}))
    for entry in board.entries:
        _entry_page(board, entry, out)
    (folder / "index.html").write_text(_page(board.title, "\n".join(body), 1))
    return titles


SUBMIT = """<p>Score your own method on any board's dataset with the same metrics, splits and
paired comparisons as the built-in rows:</p>
<pre>rsobench generate --spec iss-ladder          # the dataset (or any shipped spec: rsobench list specs)
rsobench score mine.csv --dataset DATA/iss-ladder-1.0.0 --condition r0-105mm --task pose --label mine
rsobench leaderboard --results results --out results/leaderboard</pre>
<p>A pose file holds one row per test image: <code>sample_id</code> and a rotation (quaternion
<code>qw, qx, qy, qz</code>, or <code>r00..r22</code> row-major, body to camera, OpenCV camera frame);
a recovery file names an image per sample. SPEED+ label files are read too. The record says
<code>method.kind = "submitted"</code> with your file's sha256; its rows are marked on the
tables. See <code>docs/cli.md</code> (rsobench score) and <code>docs/conventions.md</code>.</p>"""


def build_site(results: str | Path = "leaderboard", out: str | Path = "site") -> Path:
    """Write the site of the boards under ``results`` into ``out`` (replacing it whole);
    returns ``out``. SpecError when ``results`` holds no board."""
    results, out = Path(results), Path(out)
    boards = find_boards(results) if results.is_dir() else []
    if not boards:
        raise SpecError("--results", str(results), "a folder of boards (records/ folders written by rsobench "
                                                   "study or rsobench leaderboard)")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        (work / "style.css").write_text(CSS + "\n")
        (work / "sort.js").write_text(SORT_JS + "\n")
        index = ["<p>The committed boards of rsobench, built from their records alone. Each table sorts by any "
                 "column; each row links to its entries' provenance.</p>"]
        for board in boards:
            board.entries = _entries(board)
            titles = _board_page(board, work)
            index.append(f"<h2><a href=\"{board.slug}/index.html\">{_e(board.title)}</a></h2>"
                         f"<p class=\"note\">{len(board.entries)} records, {len(titles)} tables</p>{_cards_html(board)}")
        (work / "index.html").write_text(_page("rsobench leaderboards", "\n".join(index), 0))
        (work / "submit.html").write_text(_page("Submit your own predictions", SUBMIT, 0))
        if out.exists():
            old = out.with_name(f".{out.name}-old")
            shutil.rmtree(old, ignore_errors=True)
            out.rename(old)
            work.rename(out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            work.rename(out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return out
