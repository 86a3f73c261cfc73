"""The live app driven through its websocket by a scripted client (no browser).

One app (TALOS standing, paper layout, K_O = 500; simulation in its own process) is shared by the
tests of this module.
"""

import os
import random
import re
import time

import numpy as np
import pytest

from app import requests as rq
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


def uuid_of(handle) -> str:
    """The id a browser uses to address a GUI element (viser keeps it in the handle state)."""
    return handle._impl.uuid


def wait_until(predicate, timeout=60.0, period=0.05):
    """Poll predicate() until truthy (generous limit: the machine may be loaded)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(period)
    return predicate()


def wait_for(app, predicate, timeout=60.0):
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

    f, pushes = wait_for(app, push_on_link)
    assert pushes, "no push acted on the clicked link in the simulation"
    p = pushes[0]
    assert np.linalg.norm(p.point_world - hit) < 0.01  # at the clicked surface point [m]
    magnitude = f.settings.magnitude_n  # the robot's default: a fraction of its weight
    assert magnitude == app.sim.robot.ranges.click_default_n
    assert np.linalg.norm(p.force_world) == pytest.approx(magnitude, rel=1e-6)
    # tilted 45 deg off the view ray (so the camera sees the arrow), still pressing inwards
    assert p.force_world @ direction / magnitude == pytest.approx(np.cos(np.radians(45)))

    f, score = wait_for(app, lambda f: [s for s in f.scores if s.link_true == LINK and s.link_ok])
    assert score, "no estimate on the pushed link while the push acted"
    s = score[0]
    assert s.detected and s.force_est_n is not None
    # The page's own text (as received by this client) names the push and the estimate.
    wait_until(lambda: f"est. {s.link_est}" in client.all_text())
    text = client.all_text()
    assert f"push on {LINK}" in text
    assert f"est. {s.link_est}" in text


def test_poses_keep_streaming_while_the_robot_moves_and_the_page_shows_the_rtf(app, client):
    # The >= 30 Hz target is measured and printed by `python -m app soak`, not asserted: rates
    # depend on the load of the machine. This counts events: new poses of a moving hand reach
    # the browser, frame after frame.
    from app import requests as rq

    # The wave scenario swings the arms, so the hands move on every frame.
    gen = app.sim.latest().generation
    app.sim.submit(rq.LoadScenario(path=os.path.join(SCENARIOS, "wave_push.toml")))
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=120)
    assert ok
    name = "/robot/arm_left_7_link"
    before = client.position_updates[name]
    drawn = len(app._draw_times)
    assert wait_until(lambda: client.position_updates[name] - before >= 30, timeout=120)
    print(
        f"stream: server draws {app.stream_rate_hz():.1f} Hz (cost {app.draw_cost_ms():.1f} ms), "
        f"client receives {client.pose_rate_hz(name):.1f} pose/s"
    )
    assert len(app._draw_times) > drawn or len(app._draw_times) == app._draw_times.maxlen
    assert app.sim.latest().rtf > 0.0
    assert wait_until(lambda: "RTF" in client.all_text())


def test_a_click_whose_ray_misses_everything_does_nothing(app, client):
    def clicked(frame):  # a scenario an earlier test loaded may still push on its own
        return [p for p in frame.pushes if p.origin == "click"]

    n_push = len(clicked(app.sim.latest()))
    client.click_node(f"/robot/{LINK}", (0.0, 0.0, 3.0), (0.0, 0.0, 1.0))  # into the sky
    f, ev = wait_for(app, lambda f: "ignored" in f.last_event)
    assert ev
    assert len(clicked(f)) <= n_push
    assert not f.fallen
    # the browser that clicked is told why nothing happened
    assert wait_until(lambda: any("missed" in n for n in client.notifications()))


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
    f, drags = wait_for(app, lambda f: [p for p in f.pushes if p.origin == "drag"])
    assert drags
    gain = f.settings.drag_gain_n_per_m  # scaled to the robot
    np.testing.assert_allclose(drags[0].force_world, [0.0, 0.0, 0.1 * gain], atol=1e-6)
    c.drag_node("update", f"/robot/{LINK}", hit, hit + np.array([0.0, 0.0, 0.2]))
    f, longer = wait_for(
        app,
        lambda f: [p for p in f.pushes if p.origin == "drag" and p.force_world[2] > 0.19 * gain],
    )
    assert longer and longer[0].pid == drags[0].pid  # same push, force grown with the drag
    np.testing.assert_allclose(longer[0].force_world, [0.0, 0.0, 0.2 * gain], atol=1e-6)
    # far beyond the cap: the force stops at the robot's drag cap
    c.drag_node("update", f"/robot/{LINK}", hit, hit + np.array([0.0, 0.0, 5.0]))
    cap = f.settings.drag_max_n
    f, capped = wait_for(
        app, lambda f: [p for p in f.pushes if p.origin == "drag" and p.force_world[2] > 0.99 * cap]
    )
    assert capped and np.linalg.norm(capped[0].force_world) == pytest.approx(cap)
    assert len([p for p in f.pushes if p.origin == "drag"]) == 1
    c.close()  # mid-drag: no "end" sent by the client
    f, gone = wait_for(app, lambda f: not [p for p in f.pushes if p.origin == "drag"])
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
        f, ok = wait_for(app, lambda f: "push on arm_right_4_link" in f.last_event)
        assert ok
        deadline = time.time() + 60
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
    f, fell = wait_for(app, lambda f: f.fallen)
    assert fell, "a 400 N sideways push held on the torso did not topple the robot"
    deadline = time.time() + 60
    while time.time() < deadline and not app.g_fall.visible:
        time.sleep(0.05)
    assert app.g_fall.visible
    app.sim.submit(rq.Reset())
    f, up = wait_for(app, lambda f: not f.fallen and f.last_event == "reset")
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


def test_a_recording_stops_by_itself_at_its_size_limit(app, monkeypatch):
    import app.server as server

    monkeypatch.setattr(server, "RECORD_MAX_MESSAGES", 50)
    app._toggle_record()
    assert wait_until(lambda: app._recorder is None), "the recording never stopped"
    assert "the limit" in app.g_export_note.content and not app.g_export.disabled
    assert len(app._finished_recorder._messages) < 50 + 2000  # one frame's messages at most


def test_the_server_refuses_a_robot_path_from_a_browser_and_reveals_nothing(app, client):
    # a browser can send any value for any element; a path must never be loaded
    robot = app.sim.latest().config.robot  # a built-in name
    urdf = app.sim.robot.urdf_path  # a real URDF on this machine

    def refused():
        return [n for n in client.notifications() if "Robot: value refused" in n]

    for k, value in enumerate((urdf, "/no/such/file.urdf")):
        client.set_gui(uuid_of(app.g_robot), value=value)
        # one value at a time: the next is sent only once this one has been refused and put back
        assert wait_until(lambda k=k: len(refused()) > k, timeout=30), f"{value!r} was not refused"
        assert wait_until(lambda: app.g_robot.value == robot)  # put back
        # Apply now rebuilds what the dropdown shows, the built-in robot, never the path
        client.set_gui(uuid_of(app.g_apply), value=True)
    time.sleep(1.0)
    frame = app.sim.latest()
    assert frame.config.robot == robot and app.sim.robot.urdf_path == urdf
    refusals = refused()
    assert len(refusals) == 2, refusals
    assert urdf in refusals[0] and "/no/such/file.urdf" in refusals[1], refusals
    # the same words whether the path exists or not: only the choices are named
    assert refusals[0].replace(urdf, "X") == refusals[1].replace("/no/such/file.urdf", "X")
    assert all("talos" in n and "g1" in n for n in refusals)


def test_a_bogus_profile_or_scenario_does_not_stick_and_the_next_click_still_pushes(app, client):
    client.set_gui(uuid_of(app.g_profile), value="bogus")
    client.set_gui(uuid_of(app.g_scen), value="../../../etc/passwd")
    assert wait_until(
        lambda: app.g_profile.value == "step" and app.g_scen.value != "../../../etc/passwd"
    )
    client.set_gui(uuid_of(app.g_mag), value=1e9)  # out of range: clamped, then capped
    assert wait_until(lambda: app.g_mag.value <= 400.0)
    f, _ = wait_for(app, lambda f: f.settings.magnitude_n == app.sim.robot.ranges.click_max_n)
    assert f is not None and f.settings.profile == "step"
    aim = ray_onto_link(app.sim.robot, app.sim.latest(), LINK)
    client.click_node(f"/robot/{LINK}", aim[0], aim[1])
    f, pushes = wait_for(app, lambda f: [p for p in f.pushes if p.link == LINK])
    assert pushes and np.linalg.norm(pushes[0].force_world) == pytest.approx(
        app.sim.robot.ranges.click_max_n
    )
    app.sim.submit(rq.ClearPushes())
    client.set_gui(uuid_of(app.g_mag), value=app.sim.robot.ranges.click_default_n)


def test_a_loaded_scenario_sets_every_control(app, client):
    from app import requests as rq
    from app.backend import scenario_noise_scale
    from scenes import load_scenario

    path = os.path.join(SCENARIOS, "two_pushes.toml")
    sc = load_scenario(path)
    gen = app.sim.latest().generation
    app.sim.submit(rq.LoadScenario(path=path))
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=120)
    assert ok
    cfg = f.config

    def shown():
        return {
            "robot": app.g_robot.value,
            "mode": app.g_mode.value,
            "layout": app.g_layout.value,
            "gain": app.g_gain.value,
            "threshold": app.g_thr.value,
            "noise": app.g_noise.value,
            "scenario": app.g_scen.value,
            "force": app.g_mag.value,
            "drag gain": app.g_drag_gain.value,
            "duration": app.g_dur.value,
            "profile": app.g_profile.value,
            "direction": app.g_aim.value,
            "hold": app.g_hold.value,
        }

    want = {
        "robot": str(sc.sim.robot),
        "mode": sc.sim.mode,
        "layout": sc.sim.sensors,
        "gain": float(sc.estimator.get("observer_gain", 500.0)),
        "threshold": 1.0,
        "noise": round(scenario_noise_scale(sc.sim.noise), 3),
        "scenario": "two_pushes.toml",
        "force": f.settings.magnitude_n,
        "drag gain": f.settings.drag_gain_n_per_m,
        "duration": f.settings.duration_mode,
        "profile": f.settings.profile,
        "direction": f.settings.aim,
        "hold": f.settings.hold_s,
    }
    assert wait_until(lambda: shown() == want, timeout=60), (shown(), want)
    assert cfg.robot == want["robot"] and cfg.sensors == want["layout"]
    # the scenario's progress and, at its end, one summary row per event
    f, done = wait_for(app, lambda f: f.scenario is not None and f.scenario.done, timeout=180)
    assert done
    names = {p.name for p in sc.pushes}
    assert {name for name, _ in f.scenario.events} == names
    assert wait_until(lambda: "two_pushes done" in app.g_metrics.content, timeout=30)
    assert all(n in app.g_metrics.content for n in names)


def test_non_finite_rays_and_drag_points_from_a_browser_are_ignored_with_a_note(app, client):
    f0 = app.sim.latest()
    n_push = f0.push_count
    nan, inf = float("nan"), float("inf")
    client.click_node(f"/robot/{LINK}", (0.0, 0.0, nan), (1.0, 0.0, 0.0))
    client.click_node(f"/robot/{LINK}", (2.0, 0.0, 1.0), (inf, 0.0, 0.0))
    client.drag_node("start", f"/robot/{LINK}", (0.0, 0.0, inf), (0.0, 0.0, 1.0))
    assert wait_until(lambda: len([n for n in client.notifications() if "not finite" in n]) >= 3)
    f = app.sim.latest()
    assert f.push_count == n_push and not f.fallen
    assert all(np.all(np.isfinite(p.force_world)) for p in f.pushes)


def test_listening_beyond_loopback_says_what_anyone_can_do():
    from app.server import exposure_warning

    assert exposure_warning("127.0.0.1", 8080) == "" and exposure_warning("::1", 8080) == ""
    assert exposure_warning("localhost", 8080) == ""
    text = exposure_warning("0.0.0.0", 8080)
    for word in ("push", "reset", "record", "export", "anyone"):
        assert word in text


def push_until_the_metrics_show_it(app, client, link: str = LINK) -> None:
    """Click `link` and wait until the Metrics panel scores that push."""
    origin, direction, _ = ray_onto_link(app.sim.robot, app.sim.latest(), link)
    client.click_node(f"/robot/{link}", origin, direction)
    assert wait_until(lambda: f"push on {link}" in app.g_metrics.content), app.g_metrics.content


def next_gui_refresh(app) -> None:
    """Wait until the status text changes once more (the panels refresh together)."""
    shown = app.g_status.content
    assert wait_until(lambda: app.g_status.content != shown)


def test_loading_a_scenario_resets_the_metrics_of_earlier_pushes(app, client):
    push_until_the_metrics_show_it(app, client)
    gen = app.sim.latest().generation
    app.sim.submit(rq.LoadScenario(path=os.path.join(SCENARIOS, "wave_push.toml")))
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=120)
    assert ok
    # into the scenario (before its own push at 1.2 s, on the other arm), one refresh later
    assert wait_until(lambda: "scenario **wave_push**" in app.g_status.content)
    next_gui_refresh(app)
    assert f"push on {LINK}" not in app.g_metrics.content, app.g_metrics.content
    assert "last push (ended)" not in app.g_metrics.content


def test_switching_robot_and_layout_rebuilds_without_restarting_the_server(app, client):
    from app import requests as rq

    push_until_the_metrics_show_it(app, client)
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
    f, ok = wait_for(app, lambda f: f.generation > gen, timeout=120)
    assert ok, f.last_event if f else "no frame"
    assert f.robot_name == "g1" and f.config.sensors == "distal"
    assert f.config.observer_gain == 900.0
    # forces follow the robot, the metrics of the previous robot are gone
    assert f.settings.magnitude_n == app.sim.robot.ranges.click_default_n
    assert wait_until(lambda: app.g_mag.value == f.settings.magnitude_n)
    assert wait_until(lambda: app.g_robot.value == "g1" and app.g_layout.value == "distal")
    assert wait_until(lambda: "g1," in app.g_status.content)
    next_gui_refresh(app)
    assert f"push on {LINK}" not in app.g_metrics.content, app.g_metrics.content
    deadline = time.time() + 120
    while time.time() < deadline and "left_ankle_roll_link" not in app.view.link_handles:
        time.sleep(0.1)
    assert "left_ankle_roll_link" in app.view.link_handles
    assert "torso_2_link" not in app.view.link_handles
    assert app.server.get_clients()  # the browser stayed connected


def shown_time_s(c) -> float | None:
    """The simulation time [s] of the status line as last received by client c."""
    m = re.search(r"\*\*t = ([0-9.]+) s\*\*", c.all_text())
    return float(m.group(1)) if m else None


def test_a_second_browser_gets_the_whole_scene_and_runs_in_step_with_the_first(app, client):
    assert wait_until(lambda: shown_time_s(client) is not None)
    t_open = time.perf_counter()
    second = ScriptedClient(app.url)
    second.connect()
    try:
        robot_nodes = {f"/robot/{link}" for link in app.view.link_handles}
        assert robot_nodes and wait_until(lambda: robot_nodes <= second.scene_names, timeout=60)
        first_shown = wait_until(lambda: shown_time_s(second), timeout=60)
        # live: its time display advances (the simulation runs, not paused here)
        assert wait_until(lambda: (shown_time_s(second) or 0.0) > first_shown, timeout=60)
        live_s = time.perf_counter() - t_open
        assert second.scene_names >= client.scene_names & (robot_nodes | {"/floor"})
        # in step: both show the same simulation time (sampled together; the status refreshes
        # every GUI_PERIOD_S of wall time, and at most one refresh may be in flight)
        gaps = []
        for _ in range(10):
            a, b = shown_time_s(client), shown_time_s(second)
            gaps.append(abs(a - b))
            time.sleep(0.1)
        print(f"second client live after {live_s:.1f} s; shown-time gap {max(gaps):.2f} s")
        assert live_s < 60.0  # generous: the page is required within 10 s on an idle machine
        assert sorted(gaps)[len(gaps) // 2] < 1.0, gaps
    finally:
        second.close()
