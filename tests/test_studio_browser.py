"""The studio as a person uses it: the real server (``python -m ddhrl.studio``) on a free port,
driven by a headless Chromium (Debian's, through Playwright): a square drawn with the mouse
comes back sketched, with its SVG and the arm's video; an uploaded PNG is sketched, a text
file is refused on the page; two sketches asked for at once queue one behind the other.

``DDHRL_STUDIO_SCREENSHOT=PATH`` keeps a screenshot of the page with the finished square
(``docs/studio.png`` is one)."""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from PIL import Image, ImageDraw
from plot_files import svg_page_and_lines

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium")
START_UP_S = 300.0
"""How long the server may take to answer. Alone on 2 CPU cores it starts in about 20 s
(docs/studio.md); beside the other slow tests, which share those cores, several times that."""
DRAW_TO_SKETCH_S = 10.0
"""The issue's bound on the time from pressing draw to the sketch on the page (0.2-0.4 s of
sketching on the server, warm)."""

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("studio_browser")]
sync_api = pytest.importorskip(
    "playwright.sync_api", reason="Playwright's Python driver is missing: pip install -e '.[dev]'")
if CHROMIUM is None:
    # CI installs Chromium and sets DDHRL_REQUIRE_BROWSER, so a passing CI has run these tests.
    if os.environ.get("DDHRL_REQUIRE_BROWSER"):
        raise RuntimeError("DDHRL_REQUIRE_BROWSER is set but Debian's chromium is not installed")
    pytest.skip("Debian's chromium is not installed (apt-get install chromium; .ci/run does)",
                allow_module_level=True)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """The studio's URL, once it answers; its log is printed if it fails to start."""
    port, log = free_port(), tmp_path_factory.mktemp("studio") / "server.log"
    with open(log, "w") as out:
        process = subprocess.Popen([sys.executable, "-m", "ddhrl.studio", "--port", str(port)],
                                   cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)
    url, deadline = f"http://127.0.0.1:{port}/", time.monotonic() + START_UP_S
    try:
        while True:
            assert process.poll() is None, f"the studio exited:\n{log.read_text()}"
            try:
                urllib.request.urlopen(url + "api/options", timeout=5).close()
                break
            except OSError:
                assert time.monotonic() < deadline, f"the studio never answered:\n{log.read_text()}"
                time.sleep(0.5)
        ready = re.search(r"ready in [\d.]+ s", log.read_text())
        print(f"studio: {ready.group(0) if ready else 'answering'}")
        yield url, log
    finally:
        process.terminate()
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as playwright:
        # Root in a container has no user namespaces for Chromium's sandbox.
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, headless=True,
                                              args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser, server):
    """A fresh browser session on the studio's page, its choices loaded."""
    context = browser.new_context(viewport={"width": 1180, "height": 900}, accept_downloads=True)
    page = context.new_page()
    page.goto(server[0])
    page.wait_for_selector("body[data-ready='1']")
    yield page
    context.close()


def draw_square(page, side: float = 170.0) -> None:
    box = page.locator("#pad").bounding_box()
    x, y = box["x"] + (box["width"] - side) / 2, box["y"] + (box["height"] - side) / 2
    page.mouse.move(x, y)
    page.mouse.down()
    for corner in ((x + side, y), (x + side, y + side), (x, y + side), (x, y)):
        page.mouse.move(*corner, steps=12)
    page.mouse.up()


def shown(page, selector: str) -> bool:
    """Whether the image at ``selector`` has loaded and has pixels."""
    return page.eval_on_selector(selector, "img => img.complete && img.naturalWidth > 0")


def test_a_square_drawn_with_the_mouse_comes_back_sketched_with_its_svg(page, server):
    draw_square(page)
    start = time.perf_counter()
    page.click("#draw")
    page.wait_for_selector(".job[data-state='done']", timeout=1000 * DRAW_TO_SKETCH_S)
    seconds = time.perf_counter() - start
    served = re.findall(r"sketch \S+ done in .*", server[1].read_text())
    print(f"studio: pressing draw to the sketch on the page: {seconds:.2f} s ({served[-1]})")
    page.wait_for_function("() => document.querySelector('.job .frames').naturalWidth > 0")
    assert shown(page, ".job .frames")
    assert "rel-L2, real canvas" in page.inner_text(".job .metrics")
    with page.expect_download() as download:
        page.click(".job .files a[download='sketch.svg']")
    assert svg_page_and_lines(Path(download.value.path()).read_text())[1]
    page.wait_for_selector(".job .arm img", timeout=120_000)
    page.wait_for_function("() => document.querySelector('.job .arm img').naturalWidth > 0")
    if os.environ.get("DDHRL_STUDIO_SCREENSHOT"):
        time.sleep(5)  # the stroke-by-stroke GIF plays to its last frame
        page.screenshot(path=os.environ["DDHRL_STUDIO_SCREENSHOT"], full_page=True)


def test_an_uploaded_png_is_sketched(page, tmp_path):
    image = Image.new("RGB", (900, 600), "white")
    ImageDraw.Draw(image).ellipse([250, 100, 650, 500], outline="black", width=30)
    image.save(tmp_path / "circle.png")
    page.uncheck("#video")
    page.set_input_files("#upload", str(tmp_path / "circle.png"))
    page.wait_for_selector(".job[data-state='done']", timeout=60_000)
    assert page.inner_text(".job .title").startswith("circle.png: pretrained")
    page.wait_for_function("() => document.querySelector('.job .frames').naturalWidth > 0")


def test_an_uploaded_text_file_is_refused_on_the_page_and_the_next_drawing_works(page,
                                                                                   tmp_path):
    (tmp_path / "notes.txt").write_text("not a drawing\n")
    page.uncheck("#video")
    page.set_input_files("#upload", str(tmp_path / "notes.txt"))
    page.wait_for_selector("#error:not([hidden])")
    assert "not a PNG or JPEG image" in page.inner_text("#error")
    assert page.locator(".job").count() == 0
    draw_square(page)
    page.click("#draw")
    page.wait_for_selector(".job[data-state='done']", timeout=60_000)
    assert page.is_hidden("#error")


def test_two_sketches_asked_for_at_once_queue_one_behind_the_other(page):
    page.uncheck("#video")
    draw_square(page)
    page.evaluate("() => { const draw = document.getElementById('draw'); draw.click(); "
                  "draw.click(); }")
    page.wait_for_function("() => document.querySelectorAll('.job[data-state=\"done\"]')"
                           ".length === 2", timeout=60_000)
    cards = [page.locator(".job").nth(i) for i in (0, 1)]
    # A sketch takes a few hundred ms, the two requests leave within a few: one waits.
    assert sorted(int(card.get_attribute("data-ahead")) for card in cards) == [0, 1]
    waited = [card for card in cards if card.get_attribute("data-ahead") == "1"][0]
    assert waited.get_attribute("data-states").startswith("queued")
    assert waited.get_attribute("data-states").endswith("done")
