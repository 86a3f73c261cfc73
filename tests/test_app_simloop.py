"""The simulation loop's per-tick bookkeeping, frame transport and drawing poses."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import pickle

import numpy as np
import pinocchio as pin
import pytest

from app import requests as rq
from app.backend import BackendConfig
from app.interaction import PushCommand
from app.simloop import Frame, SimLoop, _PipeSender


@pytest.fixture(scope="module")
def loop():
    sl = SimLoop(BackendConfig(), realtime=False)
    sl._build(sl.config)
    sl._publish()
    return sl


def _tap(loop, link="torso_2_link", duration_s=0.05):
    b = loop._backend
    p = b.sim.surface_point(link, (0.0, 1.0, 0.0))
    cmd = PushCommand(
        link=link,
        point_world=tuple(p),
        force_world=(0.0, 40.0, 0.0),
        duration_s=duration_s,
        profile="step",
    )
    loop.submit(rq.ApplyPush(command=cmd, client_id=0))
    loop._drain()


def test_a_tap_ends_on_time_in_the_app_and_in_the_physics(loop):
    b = loop._backend
    _tap(loop)
    (pid,) = loop._pushes
    for _ in range(20):
        loop._step_once()
    assert pid in loop._pushes and pid in loop._detect_time  # acting, and detected
    assert np.abs(b.sim.data.xfrc_applied).max() > 0
    for _ in range(40):
        loop._step_once()
    assert not loop._pushes and not loop._detect_time
    assert np.abs(b.sim.data.xfrc_applied).max() == 0  # no force left behind in MuJoCo
    assert not [c for c in b.true_contacts() if c.kind == "push"]


def test_drawing_poses_equal_forward_kinematics_of_the_measured_configuration(loop):
    b = loop._backend
    for _ in range(5):
        loop._step_once()
    poses = loop._poses()
    model = b.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, b.draw_q())
    body_frames = [(i, f.name) for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY]
    assert sorted(poses) == sorted(name for _, name in body_frames)
    for i, name in body_frames:
        np.testing.assert_allclose(poses[name], data.oMf[i].homogeneous, atol=1e-12)


def test_a_frame_survives_pickling_with_its_poses(loop):
    loop._publish()
    f = loop.latest()
    g = pickle.loads(pickle.dumps(f))
    assert isinstance(g, Frame) and g.seq == f.seq and g.steps == f.steps
    assert list(g.link_poses_world) == list(f.link_poses_world)
    for k, pose in f.link_poses_world.items():
        np.testing.assert_array_equal(g.link_poses_world[k], pose)


def test_the_pipe_sender_keeps_the_newest_frame_every_message_and_the_robot_info(loop):
    loop._publish()
    f = loop.latest()

    def frame(seq, info=None):
        return dataclasses.replace(f, seq=seq, robot_info=info)

    parent, child = mp.Pipe(duplex=False)
    sender = _PipeSender(child, on_broken=lambda: None)
    # holding the sender's (re-entrant) lock keeps its thread from sending: everything queues
    with sender._cond:
        sender.put(frame(1, info=loop.robot))
        sender.put(frame(2))  # replaces frame 1 and takes its robot_info
        sender.put(("error", "boom"))
        for k in (3, 4, 5):
            sender.put(frame(k))
        sender.put(("stopped", {}))
    sender.close()
    got = []
    while parent.poll(2.0):
        got.append(parent.recv())
    assert [g.seq if isinstance(g, Frame) else g for g in got] == [
        2,
        ("error", "boom"),
        5,
        ("stopped", {}),
    ]
    assert got[0].robot_info.link_names == loop.robot.link_names and got[2].robot_info is None
    assert sender.dropped == 3


def test_a_reset_restarts_the_same_estimator_instead_of_building_one(loop):
    # building an estimator per reset grew the simulation process by ~50 MB after a fall
    b = loop._backend
    est = b.estimator
    for _ in range(20):
        loop._step_once()
    loop.submit(rq.Reset())
    loop._drain()
    assert b.estimator is est and est.observer.samples <= 2  # started over (reset steps once)
    for _ in range(5):
        loop._step_once()
    assert b.estimate is not None and b.estimate.valid
