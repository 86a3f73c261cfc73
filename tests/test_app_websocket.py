"""The live app driven through its websocket by a scripted client (no browser).

One app (TALOS standing, paper layout, K_O = 500; simulation in its own process) is shared by the
tests of this module.
"""

import os
import random
import time

import numpy as np
import pytest

from app.aim import ray_onto_link
from app.backend import BackendConfig
from app.server import App
from app.wsclient import ScriptedClient

LINK = "arm_left_4_link"
SCENARIOS = os.path.join(os.path.dirname(os.path.dirname(__file__)), "scenes", "scenarios")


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


def test_poses_keep_streaming_while_the_robot_moves_and_the_page_shows_the_rtf(app, client):
    # The >= 30 Hz target is measured and printed by `python -m app soak` (and below), not
    # asserted: timed assertions fail on a loaded machine. This checks the stream flows.
    from app import requests as rq

    # The wave scenario swings the arms, so the hands move on every frame.
    gen = app.sim.latest().generation
    app.sim.submit(rq.LoadScenario(path=os.path.join(SCENARIOS, "wave_push.toml")))
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=30)
    assert ok
    time.sleep(3.0)
    server_hz = app.stream_rate_hz()
    pose_hz = client.pose_rate_hz("/robot/arm_left_7_link")
    print(f"stream: server draws {server_hz:.1f} Hz, client receives {pose_hz:.1f} pose/s")
    assert server_hz > 5.0 and pose_hz > 5.0, (server_hz, pose_hz)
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
    c.drag_node("update", f"/robot/{LINK}", hit, hit + np.array([0.0, 0.0, 0.2]))
    f, longer = wait_for(
        app,
        lambda f: [p for p in f.pushes if p.origin == "drag" and p.force_world[2] > 59.0],
        timeout=10,
    )
    assert longer and longer[0].pid == drags[0].pid  # same push, force grown with the drag
    np.testing.assert_allclose(longer[0].force_world, [0.0, 0.0, 60.0], atol=1e-6)
    assert len([p for p in f.pushes if p.origin == "drag"]) == 1
    c.close()  # mid-drag: no "end" sent by the client
    f, gone = wait_for(app, lambda f: not [p for p in f.pushes if p.origin == "drag"], timeout=10)
    assert gone, "the drag push outlived the browser that made it"


def test_two_browsers_share_one_simulation_and_each_sees_the_others_push(app, client):
    other = ScriptedClient(app.url)
    other.connect()
    other.send_camera((-2.0, -1.5, 1.2), (0.0, 0.0, 0.9))  # its own camera
    try:
        deadline = time.time() + 10
        while time.time() < deadline and len(app.server.get_clients()) < 2:
            time.sleep(0.05)
        assert len(app.server.get_clients()) >= 2
        cams = [c.camera.position for c in app.server.get_clients().values()]
        assert not np.allclose(cams[0], cams[1])
        frame = app.sim.latest()
        origin, direction, _ = ray_onto_link(app.sim.robot, frame, "arm_right_4_link")
        other.click_node("/robot/arm_right_4_link", origin, direction)
        f, ok = wait_for(app, lambda f: "push on arm_right_4_link" in f.last_event, timeout=10)
        assert ok
        deadline = time.time() + 5
        while time.time() < deadline and "push on arm_right_4_link" not in client.all_text():
            time.sleep(0.1)
        assert "push on arm_right_4_link" in client.all_text()  # the first browser sees it
    finally:
        other.close()


def test_a_fall_shows_a_message_and_a_reset_button_and_reset_stands_the_robot_up(app):
    from app import requests as rq
    from app.interaction import PushCommand

    f = app.sim.latest()
    p = f.link_poses_world["torso_2_link"][:3, 3]
    app.sim.submit(
        rq.ApplyPush(
            command=PushCommand(
                link="torso_2_link",
                point_world=tuple(p),
                force_world=(0.0, 400.0, 0.0),
                duration_s=None,
                profile="step",
            )
        )
    )
    f, fell = wait_for(app, lambda f: f.fallen, timeout=30)
    assert fell, "a 400 N sideways push held on the torso did not topple the robot"
    deadline = time.time() + 3
    while time.time() < deadline and not app.g_fall.visible:
        time.sleep(0.05)
    assert app.g_fall.visible
    app.sim.submit(rq.Reset())
    f, up = wait_for(app, lambda f: not f.fallen and f.last_event == "reset", timeout=10)
    assert up and not f.pushes


def test_record_then_export_writes_a_standalone_html_and_says_where(app, tmp_path):
    app.recordings_dir = str(tmp_path)
    app._toggle_record()
    time.sleep(1.0)
    app._toggle_record()
    path = app.export_recording()
    assert path is not None and path.startswith(str(tmp_path))
    html = open(path, encoding="utf-8").read()
    assert len(html) > 100_000 and "<html" in html.lower()


def test_switching_robot_and_layout_rebuilds_without_restarting_the_server(app, client):
    from app import requests as rq

    gen = app.sim.latest().generation
    app.sim.submit(
        rq.Rebuild(
            robot="g1",
            mode="standing",
            sensors="distal",
            observer_gain=1e9,  # out of range: clamped
            threshold_scale=1.0,
            noise_scale=0.0,
        )
    )
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=60)
    assert ok, f.last_event if f else "no frame"
    assert f.robot_name == "g1" and f.config.sensors == "distal"
    assert f.config.observer_gain == 900.0
    deadline = time.time() + 20
    while time.time() < deadline and "left_ankle_roll_link" not in app.view.link_handles:
        time.sleep(0.1)
    assert "left_ankle_roll_link" in app.view.link_handles
    assert "torso_2_link" not in app.view.link_handles
    assert app.server.get_clients()  # the browser stayed connected
