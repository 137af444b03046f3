"""The documentation site: it builds without warnings, and a real browser finds it whole.

The site is built once per test session in quick mode (``MPFC_DOCS_QUICK=1``: only the quick
gallery examples are executed, as in CI) into a temporary directory, served on 127.0.0.1 by
a thread running :mod:`http.server`, and opened in Debian's headless Chromium through its
chromedriver. The browser visits the index, every guide and every gallery page, and checks
that no internal link is broken, every image loads and no page is empty. A screenshot of the
index goes to ``out/docs/index.png``.
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import sys
import threading
import urllib.error
import urllib.parse
import urllib.request
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
SCREENSHOT = ROOT / "out" / "docs" / "index.png"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1280,900")


@pytest.fixture(scope="session")
def built_site(tmp_path_factory):
    """(html directory, sphinx-build's output) of a quick build with warnings as errors."""
    out = tmp_path_factory.mktemp("docs")
    html = out / "html"
    env = dict(os.environ, MPFC_DOCS_QUICK="1", MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "-d", str(out / "doctrees"),
         str(DOCS), str(html)],
        capture_output=True, text=True, env=env, cwd=ROOT, timeout=900,
    )
    return html, proc


def test_docs_build_without_warnings(built_site):
    html, proc = built_site
    assert proc.returncode == 0, f"sphinx-build failed (warnings are errors):\n{proc.stderr[-4000:]}"
    assert "WARNING" not in proc.stderr and "ERROR" not in proc.stderr, proc.stderr[-4000:]
    for page in ("index", "getting_started", "concepts", "benchmark", "performance", "measurements", "api/index",
                 "auto_gallery/index", *(f"guides/{p.stem}" for p in (DOCS / "guides").glob("*.md"))):
        assert (html / f"{page}.html").is_file(), page
    # the measurement pages are made from benchmarks/results: every shown number of every file is on them
    _pages_show_the_results(html)
    # every public name of mpfc has its page in the API reference
    import mpfc

    for name in mpfc.__all__:
        obj = getattr(mpfc, name)
        if not isinstance(obj, type(mpfc)) and name != "__version__":
            assert (html / "api" / "generated" / f"mpfc.{name}.html").is_file(), name


def _pages_show_the_results(html: Path) -> None:
    """Each results file's numbers (as its columns format them) are on the performance or measurements page."""
    import html as html_lib
    import json

    sys.path.insert(0, str(DOCS / "_ext"))
    import mpfc_docs

    pages = {name: html_lib.unescape((html / f"{name}.html").read_text()) for name in ("performance", "measurements")}
    both = pages["performance"] + pages["measurements"]
    missing = []
    for path in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        doc = json.loads(path.read_text())
        tables = doc.get("tables", []) or mpfc_docs.bench_tables(doc["rows"])
        for table in tables:
            for row in table["rows"]:
                for col, value in zip(table["columns"], row, strict=True):
                    if col.get("show", True) and isinstance(value, (int, float)) and not isinstance(value, bool):
                        text = mpfc_docs.format_cell(value, col.get("format"))
                        if f">{text}<" not in both:
                            missing.append((path.stem, table["title"], col["name"], text))
        assert doc["date"] in both and doc["versions"]["casadi"] in both, path.stem
    assert not missing, f"numbers of the results files not on the pages: {missing[:10]}"
    # the performance page: every back-end at every horizon, one figure per quantity against N
    rows = json.loads((ROOT / "benchmarks" / "results" / "performance.json").read_text())["rows"]
    perf = pages["performance"]
    assert perf.count("<tr") >= len(rows) + 1
    assert len(re.findall(r'<img[^>]+src="[^"]*performance-\w+\.png"', perf)) >= 6
    # commands paste: no option turned into an en dash or an em dash by the typographer
    for name, text in pages.items():
        assert not re.search(r"[\u2013\u2014][a-z]", text), (name, re.findall(r".{30}[\u2013\u2014][a-z]+", text)[:5])
    plain = re.sub(r"<[^>]+>", "", perf)
    assert "mpfc bench --out out/bench.json --horizons 20 80 --backends ipopt riccati rti" in plain


@pytest.fixture(scope="module")
def server(built_site):
    """The built site on http://127.0.0.1:PORT/, stopped after the module's tests."""
    html, proc = built_site
    if proc.returncode != 0:
        pytest.fail("the docs did not build; see test_docs_build_without_warnings")
    handler = functools.partial(_QuietHandler, directory=str(html))
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/", html
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=10)


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the base class's signature
        pass


@pytest.fixture(scope="module")
def browser():
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        pytest.skip("headless Chromium is not installed (Debian packages chromium and chromium-driver; "
                    ".ci/run installs them with apt-get where it can)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = Path(__import__("tempfile").mkdtemp(prefix="mpfc_chromium_"))
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=options, service=Service(executable_path=driver_path))
    driver.set_page_load_timeout(60)
    driver.set_script_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _page_text(browser, timeout: float = 60.0) -> str:
    """The article's text once the page is loaded and has text (``get`` returns at the load
    event; on a loaded machine the first layout can come later), or what it has at ``timeout``."""
    import time

    deadline = time.monotonic() + timeout
    while True:
        text = browser.execute_script(
            "return document.readyState === 'complete' ? "
            "(document.querySelector('article') || document.body).innerText : ''") or ""
        if len(text.strip()) >= 200 or time.monotonic() > deadline:
            return text
        time.sleep(0.2)


_WAIT_FOR_IMAGES = """
const done = arguments[arguments.length - 1];
const imgs = Array.from(document.images);
imgs.forEach(i => { i.loading = 'eager'; });
Promise.all(imgs.map(i => i.complete ? Promise.resolve() :
    new Promise(r => { i.addEventListener('load', r); i.addEventListener('error', r); })))
  .then(() => done(imgs.map(i => [i.getAttribute('src'), i.currentSrc, i.complete, i.naturalWidth])));
"""


def _pages(html: Path) -> list[str]:
    guides = sorted(f"guides/{p.name}" for p in (html / "guides").glob("*.html"))
    # sphinx-gallery's own page of execution times is a short generated table, not a gallery page
    gallery = sorted(f"auto_gallery/{p.name}" for p in (html / "auto_gallery").glob("*.html")
                     if not p.name.startswith("sg_"))
    return ["index.html", "getting_started.html", "concepts.html", "benchmark.html", "performance.html", "measurements.html",
            "api/index.html", *guides, *gallery]


def _fetch(url: str, cache: dict[str, str | None]) -> str | None:
    """The page's text, or None when the server does not have it."""
    if url not in cache:
        try:
            with urllib.request.urlopen(url, timeout=30) as resp:  # noqa: S310 - our own local server
                cache[url] = resp.read().decode("utf-8", "replace")
        except urllib.error.HTTPError:
            cache[url] = None
    return cache[url]


def test_every_page_link_and_figure_in_headless_chromium(server, browser):
    base, html = server
    pages = _pages(html)
    assert len([p for p in pages if p.startswith("guides/")]) >= 8
    assert len([p for p in pages if p.startswith("auto_gallery/plot_")]) >= 6
    cache: dict[str, str | None] = {}
    broken, bad_images, empty, figures = [], [], [], {}
    for page in pages:
        browser.get(base + page)
        text = _page_text(browser)
        if len(text.strip()) < 200:
            empty.append((page, len(text.strip())))
        for src, current, complete, width in browser.execute_async_script(_WAIT_FOR_IMAGES):
            if not (complete and width > 0):
                bad_images.append((page, src, current))
        figures[page] = browser.execute_script(
            "return document.querySelectorAll('article img.sphx-glr-single-img, article img.sphx-glr-multi-img').length")
        links = browser.execute_script("return Array.from(document.querySelectorAll('a[href]')).map(a => a.href)")
        for link in links:
            if not link.startswith(base):
                continue  # external (none should be fetched here)
            target, _, fragment = link.partition("#")
            body = _fetch(target, cache)
            if body is None:
                broken.append((page, link))
            elif fragment and not re.search(rf"""id=["']{re.escape(urllib.parse.unquote(fragment))}["']""", body):
                broken.append((page, link))
    # at 1280 px no page runs past the window: a wide table scrolls inside its own box
    too_wide = []
    for page in ("performance.html", "measurements.html"):
        browser.get(base + page)
        width = browser.execute_script(
            "return [document.documentElement.scrollWidth, window.innerWidth, "
            "Array.from(document.querySelectorAll('article table')).filter(t => {"
            "  const box = t.getBoundingClientRect(); const scroller = t.closest('.table-wrapper') || t;"
            "  return box.right > window.innerWidth && getComputedStyle(scroller).overflowX === 'visible'; }).length]")
        if width[0] > width[1] or width[2]:
            too_wide.append((page, width))
    assert not too_wide, f"pages wider than the 1280 px window (scroll width, window, tables cut off): {too_wide}"
    assert not empty, f"pages without text: {empty}"
    assert not broken, f"broken internal links (page, link): {broken[:20]}"
    assert not bad_images, f"images that did not load (page, src): {bad_images[:20]}"
    # the gallery page executed in quick mode shows its animation (a GIF that loaded above)
    assert figures["auto_gallery/plot_animation.html"] >= 1, figures
    # a screenshot of the index, for people to look at
    browser.get(base + "index.html")
    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    assert browser.save_screenshot(str(SCREENSHOT))
    from PIL import Image

    with Image.open(SCREENSHOT) as im:
        assert im.size[0] >= 800 and im.size[1] >= 600
        lo, hi = im.convert("L").getextrema()
        assert hi - lo > 100  # text on a background, not a blank page
