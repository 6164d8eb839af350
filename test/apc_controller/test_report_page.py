"""report.html: self-contained (figures embedded, no request possible), and shown by a real
browser (Debian's chromium, headless, no network, file://) with every figure displayed."""

from __future__ import annotations

import json
import re
import shutil
import struct
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from test_report import TILT, write_run

from apc_controller import report

WINDOW = (1280, 2400)  # [px] the browser's window, also the screenshot's size
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--hide-scrollbars",
                  f"--window-size={WINDOW[0]},{WINDOW[1]}")  # fmt: skip
# Appended to a copy of the page: after load, one row per image (loaded, natural width, its box
# on the page [px]); the copy's policy allows this inline script and still no request.
PROBE = """<script>window.addEventListener('load', () => {
  const rows = [...document.images].map(i => { const r = i.getBoundingClientRect();
    return [i.complete && i.naturalWidth > 0, i.naturalWidth, r.left + scrollX, r.top + scrollY,
            r.width, r.height]; });
  const pre = document.createElement('pre'); pre.id = 'apc-probe';
  pre.textContent = JSON.stringify(rows); document.body.appendChild(pre); });</script>"""


class _Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def tags(page: Path) -> list[tuple[str, dict[str, str | None]]]:
    parser = _Tags()
    parser.feed(page.read_text(encoding="utf-8"))
    return parser.tags


def png_width(data: bytes) -> int:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">I", data[16:20])[0]


def chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium is not installed: `make test` installs it (apt-get install -y "
                    "chromium); this test must run, in CI too")  # fmt: skip
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    return subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", *args],
                          capture_output=True, text=True, timeout=120)  # fmt: skip


@pytest.fixture(scope="module")
def pages(tmp_path_factory):
    """A run's page and the page comparing two runs (id falls at 2.0 s, apc stands)."""
    root = tmp_path_factory.mktemp("pages")
    write_run(root / "apc" / "bag", steps=2500)
    tilt = TILT.copy()
    tilt[2000:] = np.radians(20.0)
    write_run(root / "id" / "bag", tilt=tilt, steps=2300)
    for name in ("apc", "id"):
        report.write_report(root / name / "bag", scenario=report_scenario(), echo=False)
    result = report.compare_runs({"id": root / "id", "apc": root / "apc"}, root,
                                 scenario=report_scenario())  # fmt: skip
    assert Path(result["page"]) == root / "report.html"
    return root / "apc" / "report.html", root / "report.html"


def report_scenario() -> Path:
    return Path(__file__).resolve().parents[2] / "config" / "paper_squat.yaml"


def test_pages_are_self_contained(pages):
    run_page, compare_page = pages
    for page, n_images in ((run_page, len(report.FIGURES)), (compare_page,
                                                              1 + 2 * len(report.FIGURES))):
        found = tags(page)
        images = [a for t, a in found if t == "img"]
        assert len(images) == n_images, page
        assert all(a["src"].startswith("data:image/png;base64,") for a in images)
        assert not [t for t, _ in found if t in ("script", "link", "iframe", "object", "embed")]
        policy = [a["content"] for t, a in found if t == "meta"
                  and a.get("http-equiv") == "Content-Security-Policy"]  # fmt: skip
        assert policy and "default-src 'none'" in policy[0]
        urls = [v for _, a in found for k, v in a.items() if k in ("href", "src") and v]
        assert all(u.startswith("data:") or not re.match(r"^[a-z]+:", u) for u in urls), urls
    text = run_page.read_text()
    assert "Recording INCOMPLETE" in text  # the synthetic run lacks 10 references: said so
    assert "/apc/reference misses 10 steps" in text
    assert "config/paper_squat.yaml" in text and "dist3" in text  # the scenario, its pushes
    compare = compare_page.read_text()
    assert "Metrics side by side" in compare and ">id</th><th>apc</th>" in compare


@pytest.mark.parametrize("which", ["run", "compare"])
def test_a_real_browser_displays_every_figure(pages, tmp_path, which):
    page = pages[0] if which == "run" else pages[1]
    # 1. every image decodes, at its full resolution, and is laid out with a real size
    probe = page.with_name(f"probe_{which}.html")
    probe.write_text(page.read_text(encoding="utf-8")
                     .replace("default-src 'none';", "default-src 'none'; script-src "
                              "'unsafe-inline';").replace("</body>", PROBE + "</body>"),
                     encoding="utf-8")  # fmt: skip
    dom = chromium(tmp_path, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri())
    match = re.search(r'<pre id="apc-probe">(.*?)</pre>', dom.stdout, re.S)
    assert match, dom.stderr[-2000:]
    rows = json.loads(match.group(1))
    widths = [png_width(_png_of(img["src"])) for t, img in tags(page) if t == "img"]
    assert len(rows) == len(widths) > 0
    for (loaded, natural, _, _, width, height), png in zip(rows, widths, strict=True):
        assert loaded and natural == png
        assert width > 300 and height > 150  # displayed, not collapsed
    # 2. the page itself (unchanged): not blank, and no image box in view is empty
    shot = tmp_path / f"{which}.png"
    result = chromium(tmp_path, f"--screenshot={shot}", page.as_uri())
    assert shot.is_file(), result.stderr[-2000:]
    pixels = imread(shot)[..., :3]
    assert pixels.shape[:2] == (WINDOW[1], WINDOW[0])
    assert pixels.std() > 0.05
    in_view = [r for r in rows if r[3] + r[5] <= WINDOW[1]]
    assert in_view, "no figure in the first screen"
    for _, _, x, y, w, h in in_view:
        box = pixels[int(y) + 2 : int(y + h) - 2, int(x) + 2 : int(x + w) - 2]
        assert box.std() > 0.05, (x, y, w, h)  # lines and text, not a blank box
        assert (box < 0.5).mean() > 0.002  # dark ink: plotted lines, axes, labels


def _png_of(src: str | None) -> bytes:
    import base64

    assert src is not None
    return base64.b64decode(src.split(",", 1)[1])
