"""The live app driven through its websocket by a scripted client (no browser).

One app (TALOS standing, paper layout, K_O = 500; simulation in its own process) is shared by the
tests of this module.
"""

import random
import time

import numpy as np
import pytest

from app.aim import ray_onto_link
from app.backend import BackendConfig
from app.server import App
from app.wsclient import ScriptedClient

LINK = "arm_left_4_link"


@pytest.fixture(scope="module")
def app():
    a = App(BackendConfig(), port=random.randint(20000, 40000), verbose=False)
    yield a
    a.stop()


@pytest.fixture
def client(app):
    c = ScriptedClient(app.url)
    c.connect()
    c.send_camera((2.3, 1.5, 1.5), (0.0, 0.0, 0.85))
    deadline = time.time() + 10
    while time.time() < deadline and not app.server.get_clients():
        time.sleep(0.05)
    yield c
    c.close()


def wait_for(app, predicate, timeout=15.0):
    """Poll published frames until predicate(frame) is truthy; returns (frame, value)."""
    deadline = time.time() + timeout
    seq = 0
    while time.time() < deadline:
        f = app.sim.wait_frame(seq, timeout=0.5)
        if f is None:
            continue
        seq = f.seq
        v = predicate(f)
        if v:
            return f, v
    return None, None


def test_clicking_a_link_pushes_it_at_the_hit_point_and_an_estimate_for_it_appears(app, client):
    frame = app.sim.latest()
    aim = ray_onto_link(app.sim.robot, frame, LINK)
    assert aim is not None
    origin, direction, hit = aim
    client.click_node(f"/robot/{LINK}", origin, direction)

    def push_on_link(f):
        return [c for c in f.true_contacts if c.kind == "push" and c.link == LINK]

    f, pushes = wait_for(app, push_on_link, timeout=10)
    assert pushes, "no push acted on the clicked link in the simulation"
    p = pushes[0]
    assert np.linalg.norm(p.point_world - hit) < 0.01  # at the clicked surface point [m]
    assert np.linalg.norm(p.force_world) == pytest.approx(50.0, rel=1e-6)
    assert p.force_world @ direction / 50.0 > 0.999  # into the surface along the view ray

    f, score = wait_for(app, lambda f: [s for s in f.scores if s.link_true == LINK and s.link_ok])
    assert score, "no estimate on the pushed link while the push acted"
    s = score[0]
    assert s.detected and s.force_est_n is not None
    # The page's own text (as received by this client) names the push and the estimate.
    deadline = time.time() + 5
    while time.time() < deadline and s.link_est not in client.all_text().split("Estimates")[-1]:
        time.sleep(0.1)
    text = client.all_text()
    assert f"push on {LINK}" in text
    assert f"est. {s.link_est}" in text


def test_poses_stream_at_30_hz_or_more_while_the_robot_moves_and_the_page_shows_the_rtf(
    app, client
):
    from app import requests as rq
    from app.interaction import PushCommand

    # Keep the robot moving (a held push on the hand), then count what this client receives.
    f = app.sim.latest()
    hand = "arm_left_7_link"
    p = f.link_poses_world[hand][:3, 3]
    app.sim.submit(
        rq.ApplyPush(
            command=PushCommand(
                link=hand,
                point_world=tuple(p),
                force_world=(0.0, 0.0, 30.0),
                duration_s=None,
                profile="step",
            )
        )
    )
    time.sleep(3.0)
    server_hz = app.stream_rate_hz()
    pose_hz = client.pose_rate_hz(f"/robot/{hand}")
    app.sim.submit(rq.ClearPushes())
    assert server_hz >= 30.0
    assert pose_hz >= 30.0, f"client received {pose_hz:.1f} pose updates/s"
    assert app.sim.latest().rtf > 0.0
    assert "RTF" in client.all_text()


def test_a_click_whose_ray_misses_everything_does_nothing(app, client):
    before = app.sim.latest()
    n_push = len(before.pushes)
    client.click_node(f"/robot/{LINK}", (0.0, 0.0, 3.0), (0.0, 0.0, 1.0))  # into the sky
    f, ev = wait_for(app, lambda f: "ignored" in f.last_event, timeout=5)
    assert ev
    assert len(f.pushes) <= n_push
    assert not f.fallen


def test_ctrl_drag_pushes_along_the_drag_and_a_closing_browser_ends_the_push(app):
    c = ScriptedClient(app.url)
    c.connect()
    c.send_camera((2.3, 1.5, 1.5), (0.0, 0.0, 0.85))
    time.sleep(0.5)
    frame = app.sim.latest()
    origin, direction, hit = ray_onto_link(app.sim.robot, frame, LINK)
    end = hit + np.array([0.0, 0.0, 0.1])
    c.drag_node("start", f"/robot/{LINK}", hit, end)
    c.drag_node("update", f"/robot/{LINK}", hit, end)
    f, drags = wait_for(app, lambda f: [p for p in f.pushes if p.origin == "drag"], timeout=10)
    assert drags
    np.testing.assert_allclose(drags[0].force_world, [0.0, 0.0, 30.0], atol=1e-6)  # 300 N/m
    c.close()  # mid-drag: no "end" sent by the client
    f, gone = wait_for(app, lambda f: not [p for p in f.pushes if p.origin == "drag"], timeout=10)
    assert gone, "the drag push outlived the browser that made it"
