"""The HTML report: every image and link it names exists and is a valid PNG / SVG, the
claims table is there, TBVC grids are tables; and, where a headless Chromium exists, the page
shows every figure (skipped with the reason where no browser is installed)."""

from __future__ import annotations

import html.parser
import os
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from jointlab import experiments
from jointlab.figures import svg_path
from jointlab.report import metric_tables, write_report

PNG = b"\x89PNG\r\n\x1a\n"


class _Page(html.parser.HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.imgs: list[str] = []
        self.links: list[str] = []
        self.tables: list[str] = []
        self.cells: list[tuple[str, str]] = []  # (class, text) of each td
        self._td: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
        elif tag == "a" and "href" in a:
            self.links.append(a["href"])
        elif tag == "table":
            self.tables.append(a.get("class") or "")
        elif tag == "td":
            self._td = a.get("class") or ""
            self.cells.append((self._td, ""))

    def handle_data(self, data):
        if self._td is not None:
            cls, text = self.cells[-1]
            self.cells[-1] = (cls, text + data)

    def handle_endtag(self, tag):
        if tag == "td":
            self._td = None


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    """A report of two experiments (one hydraulic, one TBVC grid), written as reproduce
    writes it."""
    from jointlab.reproduce import section_title

    out = tmp_path_factory.mktemp("report")
    sections, claims = [], []
    for name, sets in (("hyd-step", {"settle_s": 0.3}),
                       ("tbvc-torque", {"tau_des_nm": (3.0, 10.0), "hold_s": 0.8})):
        res = experiments.run_experiment(name, sets, out_dir=out / "runs" / name)
        figs = []
        for a in res.artifacts:
            if a.endswith(".png"):
                shutil.copyfile(a, out / Path(a).name)
                shutil.copyfile(svg_path(a), out / svg_path(a).name)
                figs.append(str(out / Path(a).name))
        exp = experiments.get(name)
        sections.append({"title": section_title(name), "metrics": res.metrics,
                         "figures": figs, "bounds": {c.metric: (c.lo, c.hi)
                                                     for c in exp.claims}})
        claims += res.claims
    shutil.rmtree(out / "runs")
    return write_report(out, sections, claims, {"000": "paper A"})


def test_every_image_and_link_of_the_page_is_a_valid_file(report):
    page = _Page()
    page.feed(report.read_text(encoding="utf-8"))
    assert len(page.imgs) == 3  # hyd-step; tbvc-torque's grid and traces
    for src in page.imgs:
        data = (report.parent / src).read_bytes()
        assert data[:8] == PNG, src
    svgs = [h for h in page.links if h.endswith(".svg")]
    assert sorted(svgs) == sorted(Path(s).with_suffix(".svg").name for s in page.imgs)
    for h in page.links:
        p = report.parent / h
        assert p.is_file(), h
        if h.endswith(".svg"):
            assert ET.parse(p).getroot().tag.endswith("svg"), h
    assert page.tables.count("claims") == 1
    assert "grid" in page.tables  # tbvc-torque's omega x tau tables


def test_grid_metrics_become_omega_by_tau_tables_with_the_failures_marked():
    m = {"velocity_rms_error_rel": 0.04, "velocity_rms_error_rel_w0.3_t1": 0.02,
         "velocity_rms_error_rel_w0.3_t5": 0.07, "velocity_rms_error_rel_w1_t1": 0.01,
         "velocity_rms_error_rel_w1_t5": 0.03, "contact_force_n_w0.3_t1": 12.0}
    page = _Page()
    page.feed(metric_tables(m, {"velocity_rms_error_rel": (-float("inf"), 0.05)}))
    assert page.tables == ["metrics", "grid", "grid"]
    cells = page.cells
    assert ("", "0.04") in cells  # the worst case stays a plain metric
    marked = [t for c, t in cells if c == "n"]
    assert marked == ["0.07"]  # w0.3, t5: outside the claim's bound
    # rows omega 0.3 then 1, columns tau 1 then 5
    grid = [t for c, t in cells][2:6]
    assert grid == ["0.02", "0.07", "0.01", "0.03"]


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        found = shutil.which(name)
        if found:
            return found
    return os.environ.get("JOINTLAB_CHROMIUM")


def test_the_page_shows_every_figure_in_headless_chromium(report):
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is not installed (pip install playwright)")
    exe = _chromium()
    if exe is None:
        pytest.skip("no Chromium on this machine (install chromium, or set JOINTLAB_CHROMIUM)")
    with sync_api.sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(executable_path=exe, headless=True,
                                         args=["--no-sandbox"])
        except Exception as e:  # a browser that does not start here is no failure of ours
            pytest.skip(f"Chromium at {exe} does not start headless: {str(e)[:120]}")
        try:
            page = browser.new_page()
            page.goto(report.as_uri(), wait_until="load")
            imgs = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.getAttribute('src'), e.complete, "
                "e.naturalWidth, e.getBoundingClientRect().width])")
            rows = page.eval_on_selector_all("table.claims tr", "els => els.length")
        finally:
            browser.close()
    assert len(imgs) == 3
    for src, complete, natural_w, shown_w in imgs:
        assert complete and natural_w > 0 and shown_w > 100, f"{src} did not load"
    assert rows >= 2  # the header and the claims
