"""Screenshot of the live app in headless Debian chromium after clicking a link.

`python -m app screenshot OUT.png [--link LINK]` starts the app, resets the robot from the page,
clicks the link at its projected pixel and saves the page once the estimate is shown.
"""

from __future__ import annotations

import random
import time

from app.aim import visible_pixel
from app.backend import BackendConfig

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-background-networking",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
)


def open_page(pw, url: str, width: int = 1280, height: int = 800):
    """(browser, page) of headless Debian chromium showing url."""
    browser = pw.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    return browser, page


def click_link_and_wait(app, page, link: str, timeout_s: float = 30.0, hold_s: float = 15.0) -> str:
    """Reset from the page, click `link` at its pixel, wait for push + estimate; returns text.

    The click pushes for ``hold_s`` seconds of simulated time, and the text is taken while the
    push still acts: a tap lasts 0.5 s, and software-rendering chromium on a loaded machine
    shows the page's text up to ~8 s late (TALOS stands a 15 s, 50 N push on the chest).
    """
    from app import requests as rq
    from app.interaction import PushSettings

    app.sim.submit(rq.SetPushSettings(settings=PushSettings(duration_mode="hold", hold_s=hold_s)))
    deadline = time.time() + timeout_s
    while time.time() < deadline and not app.server.get_clients():
        time.sleep(0.2)
    clients = list(app.server.get_clients().values())
    if not clients:
        raise RuntimeError("the page never connected")
    camera = clients[0].camera
    page.wait_for_selector("canvas", timeout=timeout_s * 1e3)
    page.wait_for_function("document.body.innerText.includes('RTF')", timeout=timeout_s * 1e3)
    page.get_by_role("tab", name="Sim").click()
    page.get_by_role("button", name="Reset", exact=True).click()
    deadline = time.time() + timeout_s
    while time.time() < deadline and app.sim.latest().last_event != "reset":
        time.sleep(0.1)
    if app.sim.latest().last_event != "reset":
        raise RuntimeError("Reset from the page did not reach the simulation")
    time.sleep(1.0)
    px = visible_pixel(app.sim.robot, app.sim.latest(), camera, link)
    if px is None:
        raise RuntimeError(f"{link} is not visible from the default camera")
    box = page.locator("canvas").first.bounding_box()
    x = box["x"] + px[0] * box["width"] / camera.image_width
    y = box["y"] + px[1] * box["height"] / camera.image_height
    page.mouse.click(x, y)
    wanted = [
        f"push on {link}",
        f"Pushes acting: {link}",
        f"est. {link}",
        f"push on {link}: link right",
    ]
    # the estimate must be in the Estimates panel itself (the same text the caller checks)
    handle = page.wait_for_function(
        "(w) => { const t = document.body.innerText;"
        " const est = t.split('Estimates').pop().split('Metrics')[0];"
        " return w.every((s) => t.includes(s)) && est.includes(w[2]) ? t : null; }",
        arg=wanted,
        timeout=timeout_s * 1e3,
        polling=100,
    )
    return handle.json_value()


def live_screenshot(out_path: str, link: str = "torso_2_link") -> str:
    from playwright.sync_api import sync_playwright

    from app.server import App

    app = App(BackendConfig(), port=random.randint(20000, 60000), verbose=False)
    try:
        with sync_playwright() as pw:
            browser, page = open_page(pw, app.url)
            click_link_and_wait(app, page, link)
            time.sleep(0.2)
            page.screenshot(path=out_path)
            browser.close()
    finally:
        app.stop()
    return out_path
