"""The documentation site, built as `make docs` builds it and opened in a real browser: headless
Chromium (Debian's ``chromium``, which .ci/run installs) driven by Playwright. Every page loads
without a console error or a failed request, every internal link and image resolves, every env
card's video reaches ``loadedmetadata``, and the search box finds "transport_v0". Screenshots of
the home page and one env card are written to site/screenshots/ for a reviewer.

Skipped, with the reason, only where this machine lacks ``chromium`` or the playwright package
(CI installs both)."""

from __future__ import annotations

import functools
import http.server
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from urllib.parse import unquote, urljoin, urlparse

import pytest

REPO = Path(__file__).resolve().parent.parent
SITE = REPO / "site"
SHOTS = SITE / "screenshots"

pytestmark = pytest.mark.slow


def _browser_or_skip():
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("no `chromium` on PATH (Debian: apt-get install chromium; .ci/run installs it)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is missing (pip install -e '.[docs]'; make test installs it)")
    return chromium, sync_playwright


def _build() -> None:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    gen = subprocess.run([sys.executable, "docs/gen/build.py"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=600)
    assert gen.returncode == 0, gen.stderr[-3000:]
    build = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict"], cwd=REPO, env=env,
                           capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def site():
    chromium, sync_playwright = _browser_or_skip()
    _build()
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(_Quiet, directory=str(SITE)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            try:
                yield browser, f"http://127.0.0.1:{server.server_address[1]}/"
            finally:
                browser.close()
    finally:
        server.shutdown()


def _pages() -> list[str]:
    return sorted(str(p.relative_to(SITE)) for p in SITE.rglob("*.html")
                  if p.name != "404.html" and "assets" not in p.relative_to(SITE).parts)


def _local_target(base: str, page_url: str, href: str) -> Path | None:
    url = urlparse(urljoin(page_url, href))
    if not url.geturl().startswith(base):
        return None
    path = unquote(url.path).lstrip("/")
    return SITE / (path or "index.html")


def test_every_page_loads_clean_with_its_links_images_and_videos(site):
    browser, base = site
    pages = _pages()
    assert len(pages) >= 30 and "index.html" in pages
    problems: list[str] = []
    videos = 0
    page = browser.new_page()
    errors: list[str] = []
    page.on("console", lambda m: errors.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    page.on("requestfailed", lambda r: errors.append(f"request failed: {r.url}")
            if r.url.startswith(base) else None)
    page.on("response", lambda r: errors.append(f"HTTP {r.status}: {r.url}")
            if r.url.startswith(base) and r.status >= 400 else None)
    for name in pages:
        # leave the last page first: its requests still in flight (a video's byte ranges) are
        # aborted by the navigation, and those aborts belong to it, not to the next page
        page.goto("about:blank")
        errors.clear()
        url = base + name
        page.goto(url, wait_until="load")
        for href in page.eval_on_selector_all("a[href]", "els => els.map(e => e.getAttribute('href'))"):
            target = _local_target(base, url, href)
            if target is not None and not target.is_file():
                problems.append(f"{name}: broken link {href}")
        for src, ok in page.eval_on_selector_all(
                "img", "els => els.map(e => [e.getAttribute('src'), e.complete && e.naturalWidth > 0])"):
            if not ok:
                problems.append(f"{name}: image {src} did not load")
        count = page.eval_on_selector_all("video", "els => els.length")
        if count:
            states = page.evaluate("""() => Promise.all([...document.querySelectorAll('video')].map(v =>
                v.readyState >= 1 ? v.readyState : new Promise(done => {
                    v.addEventListener('loadedmetadata', () => done(v.readyState));
                    v.addEventListener('error', () => done(-1));
                    setTimeout(() => done(v.readyState), 30000);  // a loaded machine
                })))""")
            videos += count
            problems += [f"{name}: video {i} readyState {s}" for i, s in enumerate(states) if s < 1]
            durations = page.eval_on_selector_all("video", "els => els.map(v => v.duration)")
            problems += [f"{name}: video {i} duration {d}" for i, d in enumerate(durations) if not d > 0]
        problems += [f"{name}: {e}" for e in errors]
    page.close()
    assert problems == [], "\n".join(problems)
    assert videos == 7  # transport_v0, Tracking-v0, follow_v0 x 4 families, with the camera


def test_search_finds_transport_v0_and_screenshots(site):
    browser, base = site
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(base + "index.html", wait_until="load")
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / "home.png"), full_page=False)
    page.click("input.md-search__input")
    page.fill("input.md-search__input", "transport_v0")
    page.wait_for_selector(".md-search-result__item", timeout=20000)
    results = page.inner_text(".md-search-result__list")
    assert "transport_v0" in results
    page.goto(base + "generated/envs/transport_v0.html", wait_until="load")
    page.wait_for_function("document.querySelector('video').readyState >= 2", timeout=20000)
    page.screenshot(path=str(SHOTS / "env_card_transport_v0.png"), full_page=False)
    page.close()
    assert (SHOTS / "home.png").stat().st_size > 10_000
    assert (SHOTS / "env_card_transport_v0.png").stat().st_size > 10_000
