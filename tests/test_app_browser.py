"""The live app in a real browser: Debian chromium + Playwright clicks a link at its pixel.

The link's pixel is computed from the browser's own camera (as the page reports it to the
server) and the link's pose; the checks read the page's own text. A screenshot is kept under
artifacts/. The second test opens an exported demo from file:// with the network off.
"""

import os
import random
import re

import pytest

from app.backend import BackendConfig
from app.screenshot import CHROMIUM, click_link_and_wait, open_page
from app.server import App

ARTIFACTS = os.path.join(os.path.dirname(os.path.dirname(__file__)), "artifacts")
LINK = "torso_2_link"

pytestmark = pytest.mark.browser


def test_clicking_a_link_in_chromium_pushes_it_and_the_page_shows_the_estimate():
    from playwright.sync_api import sync_playwright

    assert os.path.exists(CHROMIUM), "Debian chromium is required (apt-get install chromium)"
    os.makedirs(ARTIFACTS, exist_ok=True)
    app = App(BackendConfig(), port=random.randint(40001, 60000), verbose=False)
    try:
        with sync_playwright() as pw:
            browser, page = open_page(pw, app.url)
            text = click_link_and_wait(app, page, LINK)
            page.screenshot(path=os.path.join(ARTIFACTS, "test_app_browser.png"))
            browser.close()
    finally:
        app.stop()
    assert f"Last: push on {LINK}" in text
    estimates = text.split("Estimates")[-1].split("Metrics")[0]
    assert f"est. {LINK}" in estimates
    metrics = text.split("Metrics")[-1]
    assert re.search(rf"push on {LINK}: link right .*position error \d+ mm", metrics)


def test_an_exported_demo_plays_from_file_with_the_network_off(tmp_path):
    from playwright.sync_api import sync_playwright

    from app.export import export_scenario
    from app.screenshot import CHROMIUM_ARGS

    scene = os.path.join(os.path.dirname(os.path.dirname(__file__)), "scenes", "scenarios")
    out = tmp_path / "demo.html"
    path, summary = export_scenario(
        os.path.join(scene, "push_torso.toml"), str(out), fps=10, speed=1.0, duration_s=0.5
    )
    assert os.path.getsize(path) > 100_000
    assert "robot fell: False" in summary
    assert 'id="proprioscope-legend"' in out.read_text(encoding="utf-8")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        ctx = browser.new_context(viewport={"width": 800, "height": 600}, offline=True)
        page = ctx.new_page()
        remote = []
        page.on(
            "request",
            lambda r: (
                remote.append(r.url) if not r.url.startswith(("file:", "data:", "blob:")) else None
            ),
        )
        page.goto(f"file://{path}")
        page.wait_for_selector("canvas", timeout=30000)
        page.wait_for_timeout(1500)
        scrub = page.locator("input").first.input_value()
        legend = page.inner_text("#proprioscope-legend")
        browser.close()
    assert "push_torso" in legend and "true contacts" in legend
    assert remote == []
    assert scrub != ""  # the playback bar of the recording is there
