"""The leaderboard site, built from the tiny study's records (and a submitted entry): every
link and image resolves, every page is well-formed HTML, each table has its rows, the
oracle and submitted rows are marked, each record has an entry page with its figures and
per-image results; a failed build leaves the previous site whole. Then the same site in a
real browser: the system's headless Chromium driven by Playwright (skipped, with the
reason, where there is none)."""

from __future__ import annotations

import json
import os
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from rsobench.bench.evaluate import evaluate
from rsobench.bench.leaderboard import build_leaderboard
from rsobench.bench.score import score
from rsobench.bench.site import build_site
from rsobench.cli import main
from rsobench.errors import SpecError

VOID = {"meta", "link", "img", "br", "hr", "input", "source", "col", "area", "base", "wbr"}


class _Checker(HTMLParser):
    """Collects links and checks that every element is closed in order."""

    def __init__(self):
        super().__init__()
        self.stack, self.links, self.errors = [], [], []

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        for key in ("href", "src"):
            if attrs.get(key):
                self.links.append(attrs[key])
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
        else:
            self.stack.pop()


def _check(page: Path) -> _Checker:
    checker = _Checker()
    text = page.read_text()
    assert text.startswith("<!DOCTYPE html>"), page
    checker.feed(text)
    checker.close()
    assert not checker.errors and not checker.stack, (page, checker.errors, checker.stack)
    return checker


@pytest.fixture(scope="module")
def site(tiny_board, tiny_dataset, tmp_path_factory):
    """A copy of the tiny study's board with a submitted pose entry (the truth itself) and
    the oracle row (``nearest-train`` on the clean renders), its tables rebuilt, and the
    site built from it."""
    root = tmp_path_factory.mktemp("site")
    board = shutil.copytree(tiny_board[0], root / "leaderboard")
    index = pd.read_parquet(tiny_dataset / "index.parquet")
    test = index[(index.split == "test")].drop_duplicates("sample_id")
    predictions = root / "mine.csv"
    test[["sample_id", *(f"r{i}{j}" for i in range(3) for j in range(3))]].to_csv(predictions, index=False)
    made = [score(tiny_dataset, predictions, "pose", label="mine", out=root / "results"),
            evaluate("nearest-train", tiny_dataset, recovery="clean", out=root / "results", progress=False)]
    for result in made:
        target = board / "records" / Path(result.record_path).relative_to(root / "results")
        target.parent.mkdir(parents=True, exist_ok=True)
        for path in (Path(result.record_path), Path(result.samples_path)):
            shutil.copy(path, target.with_name(path.name))
    build_leaderboard(board / "records", board, ["iss-tiny-1.0.0"])
    return board, build_site(board, root / "site")


def test_every_link_and_image_resolves_and_every_page_is_well_formed(site):
    _, out = site
    pages = sorted(out.rglob("*.html"))
    assert out / "index.html" in pages and out / "submit.html" in pages
    for page in pages:
        for link in _check(page).links:
            target = (page.parent / link.split("#")[0]).resolve()
            assert target.is_file(), f"{page.relative_to(out)} links {link}"
            assert not link.startswith(("http:", "https:", "//")), "no network"


def test_each_table_has_its_rows_and_marks_the_oracle_and_the_submission(site):
    board, out = site
    page = (out / "main" / "index.html").read_text()
    pose = pd.read_csv(board / "iss-tiny-1.0.0-nominal-test-pose.csv")
    assert "mine" in set(pose.method.str.removesuffix(" (submitted)"))
    section = page.split('id="iss-tiny-1.0.0-nominal-test-pose"')[1].split("</table>")[0]
    assert section.count("<tr") == len(pose) + 1                      # the header and one per row
    assert 'class="oracle"' in section and "(oracle, unranked)" in section
    assert 'class="submitted"' in section
    assert "±" in section or (pose.seeds.fillna(1) <= 1).all()          # seed spread where there are seeds
    for csv in board.glob("*.csv"):
        assert f'id="{csv.stem}"' in page


def test_each_record_has_an_entry_page_with_its_provenance_figures_and_results(site):
    board, out = site
    records = sorted((board / "records").rglob("*.json"))
    entries = sorted((out / "main" / "entries").glob("*.html"))
    assert len(entries) == len(records)
    record = json.loads((board / "records/iss-tiny-1.0.0/nominal/test/recovery/gk-tikhonov.json").read_text())
    page = out / "main" / "entries" / "iss-tiny-1.0.0-nominal-test-recovery-gk-tikhonov.html"
    text = page.read_text()
    assert record["dataset"]["spec_sha256"] in text and record["rsobench_version"] in text
    assert "gk-tikhonov-errors.png" in text and "gk-tikhonov-examples.png" in text
    assert (page.parent / "iss-tiny-1.0.0-nominal-test-recovery-gk-tikhonov.parquet").stat().st_size > 0
    submitted = next(p for p in entries if p.name.endswith("-mine.html")).read_text()
    assert "submitted file sha256" in submitted


def test_a_failed_build_leaves_the_previous_site_whole(site, tmp_path):
    board, out = site
    copy = shutil.copytree(out, tmp_path / "site")
    before = {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    broken = shutil.copytree(board, tmp_path / "leaderboard")
    (broken / "records/iss-tiny-1.0.0/nominal/test/recovery/none.json").write_text("{not json")
    with pytest.raises(SpecError, match="not JSON"):
        build_site(tmp_path / "leaderboard", copy)
    assert {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()} == before
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []    # no half-built folder left


def test_no_board_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["site", "--results", str(tmp_path / "nothing"), "--out", str(tmp_path / "site")]) == 2
    err = capsys.readouterr().err.strip()
    assert "--results" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "site").exists()


def _chromium() -> str | None:
    for name in (os.environ.get("RSOBENCH_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="module")
def browser():
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install "
                                                                   "playwright)")
    executable = _chromium()
    if executable is None:
        pytest.skip("no Chromium on this machine (apt install chromium, or RSOBENCH_CHROMIUM=/path/to/chrome); "
                    "Playwright's own browser cannot be downloaded here")
    with playwright.sync_playwright() as p:
        launched = p.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        yield launched
        launched.close()


def _open(browser, page_file: Path):
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    failed = []
    page.on("requestfailed", lambda request: failed.append(request.url))
    page.on("pageerror", lambda error: failed.append(f"script error: {error}"))
    page.goto(page_file.as_uri())
    page.wait_for_load_state("load")
    return page, failed


def test_in_a_browser_every_table_and_figure_loads(site, browser, tmp_path):
    _, out = site
    for page_file in (out / "index.html", out / "main" / "index.html", out / "submit.html"):
        page, failed = _open(browser, page_file)
        assert failed == []
        broken = page.evaluate("Array.from(document.images).filter(i => !(i.complete && i.naturalWidth > 0))"
                               ".map(i => i.src)")
        assert broken == []
        if page_file.parent.name == "main":
            assert page.locator("table.sortable").count() >= 3 and page.locator("img").count() >= 2
            page.screenshot(path=str(tmp_path / "board.png"), full_page=True)
        page.close()
    assert (tmp_path / "board.png").stat().st_size > 20_000


def test_in_a_browser_sorting_a_column_reorders_the_rows(site, browser):
    _, out = site
    page, failed = _open(browser, out / "main" / "index.html")
    table = page.locator("#iss-tiny-1\\.0\\.0-nominal-test-pose + p + table")
    headers = table.locator("th").all_inner_texts()
    column = headers.index("angular_error")

    def values():
        return [float(v) if v else None for v in table.evaluate(
            f"t => Array.from(t.tBodies[0].rows).map(r => r.cells[{column}].getAttribute('data-value'))")]

    before = values()
    table.locator("th").nth(column).click()
    ascending = values()
    assert ascending == sorted(before) and ascending != before or before == sorted(before)
    table.locator("th").nth(column).click()
    assert values() == sorted(before, reverse=True)
    assert table.locator("th").nth(column).get_attribute("aria-sort") == "descending" and failed == []


def test_in_a_browser_an_entry_page_shows_the_records_figures(site, browser, tmp_path):
    _, out = site
    page, failed = _open(browser, out / "main" / "index.html")
    page.locator("a[href$='recovery-gk-tikhonov.html']").first.click()
    page.wait_for_load_state("load")
    assert page.url.endswith("iss-tiny-1.0.0-nominal-test-recovery-gk-tikhonov.html")
    sizes = page.evaluate("Array.from(document.images).map(i => [i.getAttribute('src'), i.naturalWidth])")
    assert {src for src, width in sizes if width > 0} >= {"iss-tiny-1.0.0-nominal-test-recovery-gk-tikhonov-errors.png",
                                                          "iss-tiny-1.0.0-nominal-test-recovery-gk-tikhonov-examples.png"}
    assert "Provenance" in page.content() and failed == []
    page.screenshot(path=str(tmp_path / "entry.png"), full_page=True)
