"""Every page of the built book in headless Chromium, offline, from file://.

Run after a book build (not part of the default ``pytest`` run: the tests are marked ``browser``
and pyproject's addopts deselect that marker)::

    .venv/bin/python -m pytest -m browser tests/browser
    EKM_BOOK_HTML=build/jbapi/_build/html .venv/bin/python -m pytest -m browser tests/browser

Each page is loaded with every http(s) and ws(s) request refused (blocked through the DevTools
protocol, and a dead proxy behind that), then, once MathJax has typeset it, fails on

* a console error (a script error, a file that failed to load, a refused request, ...);
* a request for anything but a file of the book (any non-file URL: another host; data:, blob:
  and about: URLs request nothing and are allowed);
* a MathJax error, or math that MathJax did not typeset;
* an image that does not load (``img.decode()`` rejects);
* an output cell with stderr or a traceback (myst-nb's ``output stderr`` and ``output
  traceback`` classes, or "Traceback (most recent call last)" in any output);
* a table whose rows do not all have as many cells as its first (header) row (colspans and
  rowspans counted);
* an animation player (``ekm_lite.plotting.animation_html``) with a button that does not draw
  an SVG icon of non-zero size, or whose label has a character outside Latin-1 (a glyph the
  reader's fonts may lack: an empty box); and no player at all on a page of ANIMATION_PAGES
  that has cell outputs (a book built without executing its notebooks has none).

It saves screenshots of three pages (the top 6000 px) under build/screenshots (or
$EKM_SCREENSHOTS). Chromium and chromedriver: /usr/bin/chromium and /usr/bin/chromedriver (the
Debian packages chromium and chromium-driver, which scripts/setup.sh installs when run as root),
or $EKM_CHROMIUM and $EKM_CHROMEDRIVER. Without them the tests skip, saying how to get them;
under CI (CI=true) they fail instead.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser

ROOT = Path(__file__).resolve().parents[2]
BOOK = Path(os.environ.get("EKM_BOOK_HTML", ROOT / "book" / "_build" / "html")).resolve()
SCREENSHOTS = Path(os.environ.get("EKM_SCREENSHOTS", ROOT / "build" / "screenshots"))
SCREENSHOT_PAGES = ("intro.html", "05_double_well_results.html", "07_mpc.html")
SCREENSHOT_MAX_HEIGHT = 6000
ANIMATION_PAGES = ("06_quadruped.html", "07_mpc.html")  # each shows an animation_html player
IN_CI = os.environ.get("CI", "").lower() == "true"

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--window-size=1280,1000",
         # behind the DevTools block: an http(s) request that got through goes to a dead proxy
         "--proxy-server=http://127.0.0.1:9", "--proxy-bypass-list=<-loopback>"]
BLOCKED = ["http://*", "https://*", "ws://*", "wss://*"]
HOW_TO_GET = (
    "The browser test needs Chromium and its chromedriver. Debian/Ubuntu: `apt-get install "
    "chromium chromium-driver` (scripts/setup.sh does it when run as root); macOS: `brew install "
    "--cask chromium chromedriver` (or Google Chrome and the chromedriver of its version); then "
    "set EKM_CHROMIUM and EKM_CHROMEDRIVER if they are not on the PATH. "
    "Selenium comes with the test extra: pip install -e '.[test]'.")

BROWSERS = ["/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome",
            "/Applications/Chromium.app/Contents/MacOS/Chromium",
            "/Applications/Google Chrome.app/Contents/MacOS/Google Chrome"]
DRIVERS = ["/usr/bin/chromedriver", "chromedriver"]


def _pages() -> list[str]:
    if not BOOK.is_dir():
        return []
    return sorted(p.relative_to(BOOK).as_posix() for p in BOOK.rglob("*.html")
                  if not p.relative_to(BOOK).parts[0].startswith("_"))


PAGES = _pages()


def _unavailable(why: str):
    if IN_CI:
        pytest.fail(f"{why} (CI=true: the browser test never skips). {HOW_TO_GET}", pytrace=False)
    pytest.skip(f"{why}. {HOW_TO_GET}")


def _find(env: str, candidates: list[str]) -> str | None:
    for name in [os.environ.get(env)] + candidates:
        if name and (found := shutil.which(name) or (Path(name).is_file() and name)):
            return found
    return None


@pytest.fixture(scope="session")
def browser(tmp_path_factory):
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _unavailable("selenium is not installed")
    chromium, chromedriver = _find("EKM_CHROMIUM", BROWSERS), _find("EKM_CHROMEDRIVER", DRIVERS)
    if chromium is None or chromedriver is None:
        _unavailable("no " + " and no ".join(
            name for name, path in (("Chromium", chromium), ("chromedriver", chromedriver))
            if path is None) + " found")
    os.environ.setdefault("SE_OFFLINE", "true")  # Selenium Manager: never download anything
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(chromedriver), options=options)
    try:
        driver.set_page_load_timeout(60)
        driver.set_script_timeout(60)
        driver.execute_cdp_cmd("Network.enable", {})
        driver.execute_cdp_cmd("Network.setBlockedURLs", {"urls": BLOCKED})
        yield driver
    finally:
        driver.quit()


# Resolves once MathJax 3 has typeset the page (its startup promise), or at once without it.
WAIT_FOR_MATHJAX = """
const done = arguments[arguments.length - 1];
const math = document.querySelectorAll('.math').length;
if (!window.MathJax) { done({mathjax: false, math: math}); return; }
const timer = setTimeout(() => done({mathjax: true, math: math, timeout: true}), 30000);
(function poll() {
  const startup = window.MathJax.startup;
  if (!(startup && startup.promise)) { setTimeout(poll, 50); return; }
  startup.promise.then(
    () => { clearTimeout(timer); done({mathjax: true, math: math}); },
    (e) => { clearTimeout(timer); done({mathjax: true, math: math, error: String(e)}); });
})();
"""

# The sources of the images that do not load (lazy ones are made eager first).
BROKEN_IMAGES = """
const done = arguments[arguments.length - 1];
const images = Array.from(document.images);
images.forEach((img) => { if (img.loading === 'lazy') img.loading = 'eager'; });
Promise.all(images.map((img) => img.decode().then(
  () => null, () => (img.getAttribute('src') || '(no src)').slice(0, 120))))
  .then((bad) => done(bad.filter((src) => src !== null)));
"""

DOM_PROBLEMS = """
const problems = [];
const text = (e, n) => e.textContent.replace(/\\s+/g, ' ').trim().slice(0, n);
document.querySelectorAll('mjx-merror').forEach((e) => problems.push(
  'MathJax error: ' + (e.getAttribute('data-mjx-error') || text(e, 200))));
document.querySelectorAll('span.math, div.math').forEach((e) => {
  if (!e.querySelector('mjx-container')) problems.push('math not typeset: ' + text(e, 120));
});
document.querySelectorAll('.output.stderr, .output.traceback').forEach((e) => problems.push(
  'output cell with ' + (e.classList.contains('stderr') ? 'stderr' : 'a traceback') + ': ' +
  text(e.querySelector('pre') || e, 300)));
document.querySelectorAll('.output:not(.stderr):not(.traceback)').forEach((e) => {
  if (e.textContent.includes('Traceback (most recent call last)'))
    problems.push('output cell with a traceback: ' + text(e, 300));
});
document.querySelectorAll('table').forEach((table, i) => {
  const rows = Array.from(table.rows), carry = [], widths = [];
  rows.forEach((row, r) => {
    let width = carry[r] || 0;
    for (const cell of row.cells) {
      width += cell.colSpan;
      for (let k = 1; k < cell.rowSpan; k++) carry[r + k] = (carry[r + k] || 0) + cell.colSpan;
    }
    widths.push(width);
  });
  const bad = widths.findIndex((w) => w !== widths[0]);
  if (bad > 0) {
    const label = table.caption ? text(table.caption, 80) : text(rows[0], 80);
    problems.push(`table ${i + 1} ("${label}"): the header row has ${widths[0]} cells, ` +
                  `row ${bad + 1} has ${widths[bad]}: "${text(rows[bad], 120)}"`);
  }
});
return problems;
"""

# The animation players' buttons (matplotlib's to_jshtml player, as ekm_lite.plotting.
# animation_html rewrites it): each must draw an inline SVG icon of non-zero size, and no
# character a font could lack (a Font Awesome <i> with its stylesheet blocked is 0 x 0; a
# character icon such as U+23EE has no SVG and is an empty box in Debian's default fonts).
PLAYER_PROBLEMS = """
const problems = [], groups = document.querySelectorAll('.anim-buttons');
groups.forEach((group, g) => {
  const buttons = group.querySelectorAll('button');
  if (buttons.length !== 9) problems.push(`player ${g + 1}: ${buttons.length} buttons, not 9`);
  buttons.forEach((button) => {
    const label = button.textContent.replace(/\\s+/g, ' ').trim();
    const name = `player ${g + 1}, button "${button.title || label}"`;
    if (/[^\\u0000-\\u00ff]/.test(label))
      problems.push(`${name}: draws the character "${label}", a glyph a font may lack`);
    const svg = button.querySelector('svg');
    if (!svg) { problems.push(`${name}: no SVG icon`); return; }
    const box = svg.getBoundingClientRect();
    const shapes = Array.from(svg.querySelectorAll('path, rect, polygon, circle, line'));
    if (!(box.width > 0 && box.height > 0))
      problems.push(`${name}: its SVG icon is ${box.width} x ${box.height} px`);
    else if (!shapes.some((s) => { const b = s.getBBox(); return b.width > 0 && b.height > 0; }))
      problems.push(`${name}: its SVG icon draws no shape`);
  });
});
return {players: groups.length, problems: problems,
        outputs: document.querySelectorAll('.cell_output').length};
"""


def _settled(driver) -> bool:
    """The page has loaded and is not about to redirect (index.html is a meta refresh)."""
    return driver.execute_script(
        "return document.readyState === 'complete' && "
        "!document.querySelector('meta[http-equiv=\"Refresh\" i]')")


def _requests(driver) -> list[str]:
    """URLs the page requested that are not files of the book."""
    book = BOOK.as_uri() + "/"
    outside = []
    for entry in driver.get_log("performance"):
        message = json.loads(entry["message"])["message"]
        if message["method"] == "Network.requestWillBeSent":
            url = message["params"]["request"]["url"]
        elif message["method"] == "Network.webSocketCreated":
            url = message["params"]["url"]
        else:
            continue
        if url.startswith(("data:", "blob:", "about:")):
            continue
        if not url.startswith(book):
            outside.append(url[:200])
    return sorted(set(outside))


def _screenshot(driver, page: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    size = driver.execute_cdp_cmd("Page.getLayoutMetrics", {})["cssContentSize"]
    clip = {"x": 0, "y": 0, "width": size["width"],
            "height": min(size["height"], SCREENSHOT_MAX_HEIGHT), "scale": 1}
    shot = driver.execute_cdp_cmd("Page.captureScreenshot",
                                  {"format": "png", "captureBeyondViewport": True, "clip": clip})
    (SCREENSHOTS / (Path(page).stem + ".png")).write_bytes(base64.b64decode(shot["data"]))


NO_BOOK = (f"no HTML pages under {BOOK}: build the book first (scripts/build_book.sh), or point "
           "EKM_BOOK_HTML at a built book's html folder")


def test_book_is_built():
    assert PAGES, NO_BOOK
    assert all(page in PAGES for page in SCREENSHOT_PAGES), f"{SCREENSHOT_PAGES} not all in {BOOK}"


PAGE_LIMIT_MB = 3.0  # what a reader downloads for one page: its HTML and the images it shows


def test_no_page_weighs_over_3_mb():
    heavy = {}
    for page in PAGES:
        html = (BOOK / page).read_text(encoding="utf-8", errors="replace")
        images = {BOOK / src for src in _local_images(html)}
        size = (BOOK / page).stat().st_size + sum(p.stat().st_size for p in images if p.is_file())
        if size > PAGE_LIMIT_MB * 2**20:
            heavy[page] = round(size / 2**20, 1)
    assert not heavy, f"pages over {PAGE_LIMIT_MB} MB (HTML plus images): {heavy}"


def _local_images(html: str) -> list[str]:
    import re

    return [src for src in re.findall(r'<img[^>]+src="([^"#?]+)', html)
            if not src.startswith(("data:", "http:", "https:"))]


@pytest.mark.parametrize("page", PAGES or [None])  # no pages: one test that fails, not a skip
def test_page(browser, page):
    if page is None:
        pytest.fail(NO_BOOK, pytrace=False)
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.support.ui import WebDriverWait

    if browser.current_url.startswith("file:"):  # every page as a first visit: no stored mode
        browser.execute_script("localStorage.clear(); sessionStorage.clear();")
    browser.get_log("browser")  # drop what earlier pages left
    browser.get_log("performance")
    browser.get((BOOK / page).as_uri())
    WebDriverWait(browser, 60, ignored_exceptions=(WebDriverException,)).until(_settled)
    mathjax = browser.execute_async_script(WAIT_FOR_MATHJAX)
    broken = browser.execute_async_script(BROKEN_IMAGES)
    problems = browser.execute_script(DOM_PROBLEMS)
    players = browser.execute_script(PLAYER_PROBLEMS)
    problems += players["problems"]
    if Path(page).name in ANIMATION_PAGES and players["outputs"] and not players["players"]:
        problems.append("no animation player (an animation_html output) on the page")
    if Path(page).name in SCREENSHOT_PAGES:
        _screenshot(browser, page)
    if mathjax.get("timeout") or mathjax.get("error"):
        problems.append(f"MathJax did not finish typesetting: {mathjax}")
    if mathjax["math"] and not mathjax["mathjax"]:
        problems.append(f"{mathjax['math']} math elements but no MathJax on the page")
    problems += [f"broken image: {src}" for src in broken]
    problems += [f"request outside the book: {url}" for url in _requests(browser)]
    problems += [f"console error: {entry['message'][:300]}" for entry in browser.get_log("browser")
                 if entry["level"] == "SEVERE"]
    assert not problems, f"{page}: {len(problems)} problems\n  " + "\n  ".join(problems)


def test_player_check_on_generated_pages(browser, tmp_path):
    """PLAYER_PROBLEMS itself: it passes animation_html's player and fails the old icons."""
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np

    from ekm_lite.plotting import animate_double_well, animation_html

    anim = animate_double_well({"a": np.zeros(3)}, target=1.0, dpi=20)
    raw = anim.to_jshtml()  # Font Awesome icons, their stylesheet blocked here
    old = raw  # the character icons animation_html used to draw
    for icon, text in {"minus": "&minus;", "fast-backward": "&#x23EE;",
                       "step-backward": "&#x25C1;|", "play fa-flip-horizontal": "&#x25C0;",
                       "pause": "&#x23F8;", "play": "&#x25B6;", "step-forward": "|&#x25B7;",
                       "fast-forward": "&#x23ED;", "plus": "+"}.items():
        old = old.replace(f'<i class="fa fa-{icon}"></i>', text)
    found = {}
    for name, body in (("good", animation_html(anim)), ("raw", raw), ("old", old)):
        path = tmp_path / f"{name}.html"
        path.write_text(f"<!DOCTYPE html><html><body>{body}</body></html>", encoding="utf-8")
        browser.get(path.as_uri())
        found[name] = browser.execute_script(PLAYER_PROBLEMS)
    assert found["good"] == {"players": 1, "problems": [], "outputs": 0}, found["good"]
    assert found["raw"]["players"] == 1 and len(found["raw"]["problems"]) == 9, found["raw"]
    assert found["old"]["players"] == 1 and len(found["old"]["problems"]) >= 9, found["old"]
