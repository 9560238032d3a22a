"""report.html in a real browser: headless Chromium (Debian `chromium`) renders the page `compare` wrote.

After rendering, the DOM holds the coverage table of metrics.json and one PNG data URI per figure;
the browser decoded every image at its PNG header's size; and the screenshot shows each figure,
painted where the browser laid it out. Chromium is driven as a plain subprocess (`--dump-dom`,
`--screenshot`), each call with its own throw-away profile.
"""

import base64
import io
import json
import re
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image

from phasefusion.eval.compare import compare_run
from phasefusion.eval.report import UNITS

from .simruns import simulated

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
DURATION_S = 20.0  # the drive of tests/test_eval_compare.py: slips, so every figure has something to show
WINDOW_WIDTH_PX = 1400  # wider than the page's 1300 px column: figures are drawn at their layout width
PROBE_HEIGHT_PX = 4000  # any height: the probe measures the page, and the screenshot then takes all of it
VIRTUAL_TIME_MS = 5000  # the page has no scripts of its own; data-URI images are loaded well within this
CHROMIUM_TIMEOUT_S = 60
PNG_PREFIX = "data:image/png;base64,"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
INK_LEVEL = 0.9  # a pixel is ink (not white paper) when a colour channel is below this
MIN_INK_FRACTION = 0.02  # every figure has more ink than this (measured 0.036 … 0.46 on this drive)
RTOL_INK = 0.25  # screenshot's ink in a figure's box / the PNG's own (measured 0.99 … 1.15: resampling)
INK_GRID = 8  # the figure and its box in the screenshot, compared as 8 × 8 block means of grey
MIN_CORRELATION = 0.95  # measured ≥ 0.9996 with its own box, ≤ 0.57 with another's

# Appended to a copy of the report (never to the report itself): after the load event, what the
# browser made of each <img> and where it drew it (the content box, page coordinates in CSS px).
# naturalWidth/Height stay 0 for an image with no readable header; a truncated PNG keeps its header's
# size (Chromium decodes progressively): decoding the data URI and the screenshot's comparison catch it.
PROBE_SCRIPT = """<script>
window.addEventListener("load", function () {
  var images = Array.prototype.map.call(document.images, function (im) {
    var box = im.getBoundingClientRect();  // the border box: clientLeft/Top step inside the border
    return {complete: im.complete, natural_w: im.naturalWidth, natural_h: im.naturalHeight,
            left: box.left + window.scrollX + im.clientLeft, top: box.top + window.scrollY + im.clientTop,
            w: im.clientWidth, h: im.clientHeight};
  });
  var pre = document.createElement("pre");
  pre.id = "probe";
  pre.textContent = JSON.stringify({images: images, page_w: document.documentElement.scrollWidth,
                                    page_h: document.documentElement.scrollHeight});
  document.body.appendChild(pre);
});
</script>
"""


def _chromium(tmp: Path, url: str, height_px: int, *args: str) -> subprocess.CompletedProcess:
    """One headless Chromium run; a fresh profile so concurrent runs never hand off to each other."""
    profile = Path(tmp) / f"profile-{len(list(Path(tmp).glob('profile-*')))}"
    command = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               "--no-first-run", "--force-device-scale-factor=1", f"--user-data-dir={profile}",
               f"--window-size={WINDOW_WIDTH_PX},{height_px}", f"--virtual-time-budget={VIRTUAL_TIME_MS}",
               *args, url]
    done = subprocess.run(command, capture_output=True, text=True, timeout=CHROMIUM_TIMEOUT_S)
    assert done.returncode == 0, done.stderr[-2000:]  # stderr also carries harmless D-Bus complaints
    return done


class _Dom(HTMLParser):
    """Tables by id (rows of cell texts) and <img> sources of the serialised DOM."""

    def __init__(self):
        super().__init__()
        self.images, self.tables = [], {}
        self._table, self._cell = None, None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src") or "")
        elif tag == "table":
            self._table = attrs.get("id")
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append("".join(self._cell).strip())
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


def _png_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, which the PNG standard puts first."""
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _ink(pixels: np.ndarray) -> float:
    """Share of pixels with some colour channel below INK_LEVEL."""
    return float(np.mean(np.any(pixels[..., :3] < INK_LEVEL, axis=-1)))


def _blocks(pixels: np.ndarray) -> np.ndarray:
    """Grey level averaged over an INK_GRID × INK_GRID grid: insensitive to how the browser resamples."""
    grey = pixels[..., :3].mean(axis=-1)
    rows = np.linspace(0, grey.shape[0], INK_GRID + 1).astype(int)
    cols = np.linspace(0, grey.shape[1], INK_GRID + 1).astype(int)
    return np.array([[grey[rows[i]:rows[i + 1], cols[j]:cols[j + 1]].mean() for j in range(INK_GRID)]
                     for i in range(INK_GRID)])


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """(report.html, metrics.json as a dict) of a 20 s `slips` drive compared with all three estimators."""
    if not Path(CHROMIUM).is_file():
        pytest.skip("headless Chromium not found (Debian package `chromium`; .ci/run installs it)")
    result, meta, folder = simulated(tmp_path_factory, "slips", 3, duration_s=DURATION_S)
    out = tmp_path_factory.mktemp("compare")
    compare_run(result.run_toml, out, progress=False)
    return out / "report.html", json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def rendered(report, tmp_path_factory):
    """The report's DOM as Chromium serialises it after rendering, parsed."""
    html, metrics = report
    done = _chromium(tmp_path_factory.mktemp("dom"), html.as_uri(), PROBE_HEIGHT_PX, "--dump-dom")
    dom = _Dom()
    dom.feed(done.stdout)
    dom.close()
    return dom, metrics


@pytest.fixture(scope="module")
def probed(report, tmp_path_factory):
    """What the browser made of each image (a copy of the report with PROBE_SCRIPT), and the page's size."""
    html, metrics = report
    tmp = tmp_path_factory.mktemp("probe")
    text = html.read_text(encoding="utf-8")
    assert text.count("</body>") == 1
    copy = tmp / "probe.html"
    copy.write_text(text.replace("</body>", PROBE_SCRIPT + "</body>"), encoding="utf-8")
    done = _chromium(tmp, copy.as_uri(), PROBE_HEIGHT_PX, "--dump-dom")
    found = re.search(r'<pre id="probe">(.*?)</pre>', done.stdout, re.S)
    assert found, "the probe script did not run: no load event within the virtual time budget"
    return json.loads(found.group(1))


def test_the_rendered_dom_has_the_coverage_table_of_metrics_json(rendered):
    dom, metrics = rendered
    estimators = metrics["estimators"]
    names = list(estimators)
    columns = list(next(iter(estimators.values()))["columns"])
    assert names == ["filter", "batch", "isam2"] and len(columns) == 10
    header, *rows = dom.tables["coverage"]
    assert header == ["quantity", *names]
    assert len(rows) == len(columns)  # one row per column, one cell per estimator in it
    for row, c in zip(rows, columns):  # each share with the band an honest estimator's falls in on this run
        cells = []
        for n in names:
            figures = estimators[n]["columns"][c]
            low, high = figures["coverage_k2_band"]
            cells.append(f"{100 * figures['coverage_k2']:.1f} % [{100 * low:.0f}–{100 * high:.0f}]")
        assert row == [UNITS[c][0], *cells]


def test_every_image_is_a_png_data_uri_that_decodes_at_its_header_size(rendered):
    dom, metrics = rendered
    figures = [name for name in metrics["outputs"] if name.endswith(".png")]
    assert len(dom.images) == len(figures) == 7
    for src in dom.images:
        assert src.startswith(PNG_PREFIX), src[:60]
        data = base64.b64decode(src[len(PNG_PREFIX):], validate=True)
        width, height = _png_size(data)
        pixels = image.imread(io.BytesIO(data), format="png")
        assert min(width, height) > 0 and pixels.shape[:2] == (height, width)


def test_the_browser_decoded_every_image_at_its_png_size(probed, rendered):
    dom, metrics = rendered
    assert len(probed["images"]) == len(dom.images)
    for im, src in zip(probed["images"], dom.images):
        width, height = _png_size(base64.b64decode(src[len(PNG_PREFIX):]))
        assert im["complete"] and (im["natural_w"], im["natural_h"]) == (width, height)
        assert 0 < im["w"] <= WINDOW_WIDTH_PX and im["h"] > 0  # laid out, inside the window's width


def test_the_screenshot_shows_each_figure_where_the_browser_laid_it_out(report, rendered, probed, tmp_path):
    html, metrics = report
    dom, _ = rendered
    page_h = int(np.ceil(probed["page_h"]))
    assert probed["page_w"] <= WINDOW_WIDTH_PX
    shot = tmp_path / "report.png"
    _chromium(tmp_path, html.as_uri(), page_h, f"--screenshot={shot}")
    pixels = image.imread(shot)
    assert pixels.shape[:2] == (page_h, WINDOW_WIDTH_PX)  # the whole page, one CSS pixel per pixel
    for k, (im, src) in enumerate(zip(probed["images"], dom.images)):
        figure = image.imread(io.BytesIO(base64.b64decode(src[len(PNG_PREFIX):])), format="png")
        top, left = round(im["top"]), round(im["left"])
        box = pixels[top:top + round(im["h"]), left:left + round(im["w"])]
        assert box.shape[:2] == (round(im["h"]), round(im["w"])), k  # inside the screenshot
        assert _ink(figure) > MIN_INK_FRACTION, k
        assert _ink(box) == pytest.approx(_ink(figure), rel=RTOL_INK), k  # painted, not a blank or broken box
        r = np.corrcoef(_blocks(figure).ravel(), _blocks(box).ravel())[0, 1]
        assert r >= MIN_CORRELATION, (k, r)  # and it is this figure
