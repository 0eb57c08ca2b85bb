"""Draw a Plotly figure dict in headless Chromium (Debian's, browser_harness) and measure it:
the pixel boxes of its legend and axis titles, for tests that state a layout property ("the
legend covers no axis title") and for looking at a figure as it is exported.

    with FigurePage() as fp:
        boxes = fp.draw(fig, width=700, height=260, light=True, screenshot="fig.png")
        boxes["legend"], boxes["xtitle"]  # [(x0, y0, x1, y1)], pixels of the page

The page loads the plotly.js of the installed plotly package (the one the dashboard serves),
from a file: nothing goes over the network. `light=True` applies the dashboard's publication
export (assets/page.js lightLayout and scaledData) to the figure before drawing it.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from .browser_harness import CHROMIUM, CHROMIUM_ARGS

PAGE_JS = Path(__file__).parent / "dashboard" / "assets" / "page.js"


def plotly_js() -> Path:
    import plotly

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def _export_functions() -> str:
    """lightLayout and scaledData, cut out of page.js so the test draws what the export draws."""
    src = PAGE_JS.read_text()
    out = []
    for name in ("scaledData", "lightLayout"):
        a = src.index(f"function {name}(")
        depth, k = 0, src.index("{", a)
        while True:
            depth += {"{": 1, "}": -1}.get(src[k], 0)
            k += 1
            if depth == 0:
                break
        out.append(src[a:k])
    return "\n".join(out)


BOXES_JS = """
() => {
  const box = (sel) => Array.from(document.querySelectorAll(sel)).map((e) => {
    const r = e.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom];
  }).filter((b) => b[2] > b[0] && b[3] > b[1]);
  return { legend: box(".legend .bg"), xtitle: box(".xtitle, [class^='x'][class$='title']"),
           ytitle: box(".ytitle, [class^='y'][class$='title']"), points_text: box(".textpoint text") };
}
"""


class FigurePage:
    def __enter__(self):
        from playwright.sync_api import sync_playwright

        self._pw = sync_playwright().start()
        self.browser = self._pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        self._dir = tempfile.TemporaryDirectory()
        return self

    def __exit__(self, *exc):
        self.browser.close()
        self._pw.stop()
        self._dir.cleanup()

    def draw(self, fig: dict, width: int, height: int, light: bool = False, screenshot: str | None = None) -> dict:
        fig = _jsonable(fig)
        html = Path(self._dir.name) / "fig.html"
        html.write_text(
            "<html><head><style>body{margin:0}</style>"
            f"<script src='{plotly_js().as_uri()}'></script></head><body><div id='g'></div><script>"
            + _export_functions()
            + f"\nvar fig = {json.dumps(fig)}; var light = {json.dumps(light)};"
            + f"\nvar shownH = fig.layout.height || {height};"
            + "\nif (light) { fig.layout = lightLayout(fig.layout); fig.data = scaledData(fig.data, "
            + f"{height} / shownH); }}"
            + f"\nfig.layout.width = {width}; fig.layout.height = {height};"
            + "\nPlotly.newPlot('g', fig.data, fig.layout, {staticPlot: true}).then(() => { window.drawn = true; });"
            + "</script></body></html>"
        )
        page = self.browser.new_page(viewport={"width": width, "height": height})
        try:
            page.goto(html.as_uri())
            page.wait_for_function("window.drawn === true", timeout=30000)
            boxes = page.evaluate(BOXES_JS)
            if screenshot:
                page.screenshot(path=screenshot)
        finally:
            page.close()
        return boxes


def intersects(a, b) -> bool:
    """Two pixel boxes (x0, y0, x1, y1) overlap (touching edges do not)."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
