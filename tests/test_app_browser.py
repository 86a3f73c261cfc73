"""The live app in a real browser: Debian chromium + Playwright clicks a link at its pixel.

The link's pixel is computed from the browser's own camera (as the page reports it to the
server) and the link's pose; the check reads the page's own text. A screenshot is kept under
artifacts/.
"""

import os
import random
import time

import numpy as np
import pytest

from app.aim import link_center_world, project_to_pixel
from app.backend import BackendConfig
from app.picking import pick
from app.server import App

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-background-networking",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
]
ARTIFACTS = os.path.join(os.path.dirname(os.path.dirname(__file__)), "artifacts")
LINK = "torso_2_link"

pytestmark = pytest.mark.browser


def _visible_pixel(app, camera, link):
    """Pixel of a point of `link` that the camera sees first (no other link in front)."""
    import trimesh

    info = app.sim.robot
    frame = app.sim.latest()
    meshes = {
        k: trimesh.Trimesh(v, f, process=False) for k, (v, f) in info.collision_meshes.items()
    }
    c = link_center_world(info, frame, link)
    eye = np.asarray(camera.position)
    for off in [np.zeros(3)] + [np.random.default_rng(i).normal(0, 0.04, 3) for i in range(20)]:
        target = c + off
        d = (target - eye) / np.linalg.norm(target - eye)
        hit_link, hit = pick(meshes, frame.link_poses_world, eye, d)
        if hit_link == link:
            return project_to_pixel(camera, hit)
    return None


def test_clicking_a_link_in_chromium_pushes_it_and_the_page_shows_the_estimate():
    from playwright.sync_api import sync_playwright

    assert os.path.exists(CHROMIUM), "Debian chromium is required (apt-get install chromium)"
    os.makedirs(ARTIFACTS, exist_ok=True)
    app = App(BackendConfig(), port=random.randint(40001, 60000), verbose=False)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(app.url)
            deadline = time.time() + 30
            while time.time() < deadline and not app.server.get_clients():
                time.sleep(0.2)
            clients = list(app.server.get_clients().values())
            assert clients, "the page never connected"
            camera = clients[0].camera
            page.wait_for_selector("canvas", timeout=30000)
            page.wait_for_function(
                "document.body.innerText.includes('RTF')", timeout=30000
            )  # GUI up
            # Start from a freshly reset, standing robot using the page's own Reset button.
            page.get_by_role("tab", name="Sim").click()
            page.get_by_role("button", name="Reset", exact=True).click()
            deadline = time.time() + 10
            while time.time() < deadline and app.sim.latest().last_event != "reset":
                time.sleep(0.1)
            assert app.sim.latest().last_event == "reset"
            time.sleep(1.0)
            px = _visible_pixel(app, camera, LINK)
            assert px is not None, "link not visible from the default camera"
            box = page.locator("canvas").first.bounding_box()
            sx = box["width"] / camera.image_width
            sy = box["height"] / camera.image_height
            x, y = box["x"] + px[0] * sx, box["y"] + px[1] * sy
            page.mouse.click(x, y)
            wanted = [f"push on {LINK}", f"est. {LINK}", f"push on {LINK}: link right"]
            handle = page.wait_for_function(
                "(w) => { const t = document.body.innerText;"
                " return w.every((s) => t.includes(s)) ? t : null; }",
                arg=wanted,
                timeout=30000,
                polling=100,
            )
            text = handle.json_value()
            page.screenshot(path=os.path.join(ARTIFACTS, "test_app_browser.png"))
            browser.close()
        assert f"push on {LINK}" in text
        estimates = text.split("Estimates")[-1].split("Metrics")[0]
        assert f"est. {LINK}" in estimates
        assert f"push on {LINK}: link right" in text.split("Metrics")[-1]
    finally:
        app.stop()
