"""The live app in a real browser: Debian chromium + Playwright clicks a link at its pixel.

The link's pixel is computed from the browser's own camera (the default one, as the page
reports it to the server) and the link's pose; the checks read the page's own text, the arrow
mesh the page was sent and the plot data it was sent. Every wait is on a condition with a
generous limit (software rendering on a loaded 2-core machine is slow). A screenshot is kept
under artifacts/. The second test opens an exported demo from file:// with the network off.
"""

import os
import random
import re

import numpy as np
import pytest

from app.backend import BackendConfig
from app.screenshot import (
    CHROMIUM,
    click_link_and_wait,
    open_page,
    projected_extent_px,
    robot_height_px,
    wait_page_ready,
    wait_until,
)
from app.server import App

ARTIFACTS = os.path.join(os.path.dirname(os.path.dirname(__file__)), "artifacts")
LINK = "torso_2_link"

pytestmark = pytest.mark.browser


def test_a_click_from_the_default_camera_shows_a_visible_push_and_an_honest_force_plot():
    from playwright.sync_api import sync_playwright

    assert os.path.exists(CHROMIUM), "Debian chromium is required (apt-get install chromium)"
    os.makedirs(ARTIFACTS, exist_ok=True)
    app = App(BackendConfig(), port=random.randint(40001, 60000), verbose=False)
    try:
        with sync_playwright() as pw:
            browser, page = open_page(pw, app.url)
            client = wait_page_ready(app, page)
            camera = client.camera
            # the page's camera is the default one
            np.testing.assert_allclose(camera.position, app.server.initial_camera.position)
            # a long hold: a page that lags behind on a loaded machine still sees it acting
            text = click_link_and_wait(app, page, LINK, hold_s=30.0)

            # the true push's arrow, as the page was sent it, projected into the page's camera
            def drawn_arrow():
                h = app.view._overlays.get("truth/pushes")
                return h if h is not None and h.visible and len(h.faces) > 1 else None

            mesh = wait_until(drawn_arrow, 120)
            assert mesh is not None, "no true-push arrow was drawn"
            arrow_px = projected_extent_px(camera, mesh.vertices)
            robot_px = robot_height_px(app, camera)

            # during the hold, the collision-force plot (the data the page plots)
            def plot_error():
                t, f_true, f_est = app._plot_force.data
                if len(t) < 3 or f_true[-1] < 1.0:
                    return None
                return abs(f_est[-1] - f_true[-1]) / f_true[-1]

            def steady_samples():
                t, f_true, _ = (np.asarray(a) for a in app._plot_force.data)
                holding = np.flatnonzero(f_true > 0.5 * max(1.0, f_true.max(initial=0.0)))
                return int(np.sum(t[holding] >= t[holding[0]] + 0.05)) if holding.size else 0

            # the plot keeps a sample every 25 ms of simulated time: wait for a few of the hold
            wait_until(
                lambda: (e := plot_error()) is not None and e <= 0.1 and steady_samples() >= 3,
                120,
            )
            t, f_true, f_est = (np.asarray(a) for a in app._plot_force.data)
            page.screenshot(path=os.path.join(ARTIFACTS, "test_app_browser.png"), timeout=300e3)
            browser.close()
    finally:
        app.stop()
    print(
        f"arrow {arrow_px:.0f} px, robot {robot_px:.0f} px; plot true {f_true[-1]:.1f} N, "
        f"estimated {f_est[-1]:.1f} N"
    )
    assert arrow_px >= 0.2 * robot_px, (arrow_px, robot_px)
    assert f_true[-1] > 0.5 * app.sim.robot.ranges.click_default_n  # the hold is plotted
    # every plotted sample of the hold after its first 50 ms (the observer's rise, 1/K_O = 2 ms)
    # is within 10 %: the plot shows the collision force only, no feet loads
    holding = np.flatnonzero(f_true > 0.5 * f_true.max())
    steady = holding[t[holding] >= t[holding[0]] + 0.05]
    assert len(steady) >= 2
    np.testing.assert_array_less(np.abs(f_est[steady] - f_true[steady]), 0.1 * f_true[steady])
    assert re.search(rf"Last: push on {LINK}: \d+ N for 30 s", text)
    estimates = text.split("Estimates")[-1].split("Metrics")[0]
    assert "collision detected on" in estimates and f"est. {LINK}" in estimates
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
        page.set_default_timeout(300e3)
        remote = []
        page.on(
            "request",
            lambda r: (
                remote.append(r.url) if not r.url.startswith(("file:", "data:", "blob:")) else None
            ),
        )
        page.goto(f"file://{path}")
        page.wait_for_selector("canvas")
        page.wait_for_function("document.querySelectorAll('input').length > 0")
        scrub = page.locator("input").first.input_value()
        legend = page.inner_text("#proprioscope-legend")
        browser.close()
    assert "push_torso" in legend and "true contacts" in legend
    assert remote == []
    assert scrub != ""  # the playback bar of the recording is there
