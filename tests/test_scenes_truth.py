"""Ground truth: the generalized external force equals the sum of J^T F over the true contacts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from scenes import Impact, Push, SimConfig, Simulation, Table


def _jt_sum(robot, q, contacts):
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    out = np.zeros(robot.nv)
    for c in contacts:
        j = robot.link_joint_id(c.link)
        jac = pin.getJointJacobian(model, data, j, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        # LOCAL_WORLD_ALIGNED: twist of the point at the joint origin in world axes
        f = c.wrench_world[:3]
        mom = c.wrench_world[3:] + np.cross(c.point_world - data.oMi[j].translation, f)
        out += jac.T @ np.r_[f, mom]
    return out


def _touched_sim(mode: str, impactor: bool = True) -> Simulation:
    """TALOS with a gripper on a side table, a chest push and (optionally) a sphere launched at
    the right knee: every kind of external contact."""
    impacts = (
        (Impact(link="leg_right_4_link", speed=1.5, start=0.0, distance=0.05),) if impactor else ()
    )
    sim = Simulation(
        SimConfig(
            robot="talos",
            mode=mode,
            sensors="distal",
            settle=0.1,
            tables=(Table(center_xy=(0.15, 0.46), size=(0.3, 0.16, 0.05), press=0.004),),
            impacts=impacts,
        )
    )
    sim.add_push(Push(link="torso_2_link", point_link=(0.1, 0.0, 0.1), force_world=(0, 40, 10)))
    return sim


@pytest.mark.parametrize("mode", ["standing", "fixed"])
def test_tau_ext_equals_sum_of_jt_f_over_contacts(mode):
    sim = _touched_sim(mode)
    kinds = set()
    worst = 0.0
    for _ in range(60):
        sim.step()
        truth = sim.truth()
        kinds |= {c.kind for c in truth.contacts}
        q = sim.measurement(noise=False).q
        expected = _jt_sum(sim.robot, q, truth.contacts)
        err = np.abs(truth.tau_ext - expected).max()
        worst = max(worst, err / max(1.0, np.abs(expected).max()))
    assert worst < 1e-9
    want = {"push", "table", "impactor"} | ({"floor"} if mode == "standing" else {"mount"})
    assert want <= kinds


@pytest.mark.parametrize("mode", ["standing", "fixed"])
def test_truth_without_floor_is_the_full_truth_minus_floor_contacts(mode):
    sim = _touched_sim(mode, impactor=False)
    seen = set()
    for k in range(30):
        sim.step()
        # either order of the two calls gives the same answers
        first = sim.truth(floor=False) if k % 2 else sim.truth()
        events, full = sim.truth(floor=False), sim.truth()
        assert first in (events, full)
        np.testing.assert_array_equal(events.tau_ext, full.tau_ext)
        np.testing.assert_array_equal(sim.true_tau_ext(), full.tau_ext)
        kept = [c for c in full.contacts if c.kind != "floor"]
        assert [(c.link, c.kind, c.source) for c in events.contacts] == [
            (c.link, c.kind, c.source) for c in kept
        ]
        for a, b in zip(events.contacts, kept, strict=True):
            np.testing.assert_array_equal(a.point_world, b.point_world)
            np.testing.assert_array_equal(a.wrench_world, b.wrench_world)
        seen |= {c.kind for c in full.contacts}
    assert {"push", "table"} <= seen


@pytest.mark.parametrize("mode", ["standing", "fixed"])
def test_event_contact_rows_are_the_contacts_of_the_truth_without_floor(mode):
    # the scorer's fast path: the same values as truth(floor=False), without the objects
    sim = _touched_sim(mode)
    kinds = set()
    for _ in range(60):
        sim.step()
        rows = sim.event_contact_rows()
        contacts = sim.truth(floor=False).contacts
        kinds |= {c.kind for c in contacts}
        assert rows == [
            (c.source, c.link, c.point_world.tolist(), c.wrench_world[:3].tolist())
            for c in contacts
        ]
    assert {"push", "table", "impactor"} <= kinds


def test_floor_carries_the_weight_while_standing():
    sim = Simulation(SimConfig(robot="talos", sensors="none", settle=0.3))
    sim.step(200)
    truth = sim.truth()
    fz = sum(c.wrench_world[2] for c in truth.contacts if c.kind == "floor")
    weight = 9.81 * sum(sim.model.body_mass[b] for b in sim.built.body.values())
    assert abs(fz - weight) < 0.01 * weight
    assert {c.link for c in truth.contacts} == {"leg_left_6_link", "leg_right_6_link"}
    assert not sim.fallen


def test_push_profiles_shape_the_applied_force():
    sim = Simulation(SimConfig(robot="talos", mode="floating", sensors="none"))
    sim.add_push(
        Push(
            link="base_link",
            point_link=(0, 0, 0),
            force_world=(10, 0, 0),
            profile="half_sine",
            start=0.0,
            duration=0.04,
        )
    )
    peak = []
    for _ in range(50):
        sim.step()
        f = [c.wrench_world[0] for c in sim.truth().contacts if c.kind == "push"]
        peak.append(f[0] if f else 0.0)
    assert max(peak) == pytest.approx(10.0, rel=1e-3)
    assert int(np.argmax(peak)) == 20
    assert peak[45] == 0.0
