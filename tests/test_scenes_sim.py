"""Simulation behaviour: standing, push survival, falls, push bookkeeping, noise."""

from __future__ import annotations

import numpy as np
import pytest

from scenes import ChannelNoise, MotionConfig, NoiseConfig, Push, SimConfig, Simulation


def _push_and_watch(sim, link, force, seconds=1.5, offset=(0.0, 0.0, 0.0)):
    point = sim.surface_point(link, force, offset)
    sim.add_push(Push(link=link, point_world=tuple(point), force_world=force, duration=0.5))
    sim.step(int(seconds / sim.dt))
    return sim.fallen


def _base_tilt_deg(sim):
    return float(np.degrees(np.arccos(min(1.0, sim.data.xmat[sim.built.base_body][8]))))


# The push matrix: torso and forearms 100 N, thighs and shins 50 N, each for 0.5 s in the four
# horizontal directions, at the surface point the push direction picks. Where that line through a
# forearm's geometry centre enters it inside the upper arm, the line is taken 4 cm lower.
_DIRECTIONS = {
    "+x": (1.0, 0.0, 0.0),
    "-x": (-1.0, 0.0, 0.0),
    "+y": (0.0, 1.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
}
_PUSHED = (
    ("torso_2_link", 100.0),
    ("arm_left_4_link", 100.0),
    ("arm_right_4_link", 100.0),
    ("leg_left_3_link", 50.0),
    ("leg_left_4_link", 50.0),
    ("leg_right_3_link", 50.0),
    ("leg_right_4_link", 50.0),
)
_LOWER = {("arm_left_4_link", "+x"), ("arm_left_4_link", "-y")}
_LOWER |= {("arm_right_4_link", "+x"), ("arm_right_4_link", "+y")}


@pytest.mark.parametrize(
    ("link", "direction", "newtons"),
    [(link, d, f) for link, f in _PUSHED for d in _DIRECTIONS],
)
def test_talos_survives_half_second_pushes(talos_none, link, direction, newtons):
    sim = Simulation(SimConfig(robot="talos", sensors="none"), robot=talos_none)
    force = tuple(newtons * c for c in _DIRECTIONS[direction])
    offset = (0.0, 0.0, -0.04) if (link, direction) in _LOWER else (0.0, 0.0, 0.0)
    assert not _push_and_watch(sim, link, force, seconds=2.5, offset=offset)
    assert _base_tilt_deg(sim) < 10.0  # back upright (or nearly) 2 s after the push


def test_a_forward_chest_push_is_met_by_the_hip_strategy_with_the_feet_flat(talos_none):
    sim = Simulation(SimConfig(robot="talos", sensors="none"), robot=talos_none)
    feet = [sim.built.body[f] for f in sim.sim_data.feet]
    point = sim.surface_point("torso_2_link", (100.0, 0.0, 0.0))
    sim.add_push(Push(link="torso_2_link", point_world=tuple(point), force_world=(100.0, 0, 0)))
    worst_foot, worst_base = 0.0, 0.0
    for _ in range(600):
        sim.step()
        worst_foot = max(worst_foot, *(1.0 - sim.data.xmat[f][8] for f in feet))
        worst_base = max(worst_base, _base_tilt_deg(sim))
    assert not sim.fallen
    assert np.degrees(np.arccos(1.0 - worst_foot)) < 1.0  # soles stay flat: no rolling on the toes
    assert 5.0 < worst_base < 35.0  # the trunk pitched into the push, well short of a fall


def test_talos_stands_with_its_com_over_the_middle_of_the_soles(talos_none):
    sim = Simulation(SimConfig(robot="talos", sensors="none"), robot=talos_none)
    m, d = sim.model, sim.data
    corners = []
    for g in sim.built.sole_geoms.values():
        half = m.geom_size[g]
        for sx in (-1, 1):
            for sy in (-1, 1):
                corners.append(d.geom_xpos[g] + d.geom_xmat[g].reshape(3, 3) @ (half * (sx, sy, 0)))
    corners = np.array(corners)
    middle = 0.5 * (corners.min(axis=0) + corners.max(axis=0))
    com = d.subtree_com[sim.built.base_body]
    np.testing.assert_allclose(com[:2], middle[:2], atol=0.003)


def test_standing_still_does_not_drift_or_sway():
    for robot in ("talos", "g1"):
        sim = Simulation(SimConfig(robot=robot, sensors="none"))
        p0 = sim.data.xpos[sim.built.base_body].copy()
        sim.step(2000)
        assert not sim.fallen
        assert np.linalg.norm(sim.data.xpos[sim.built.base_body] - p0) < 0.005
        assert np.abs(sim.data.qvel[: sim.built.nv_robot]).max() < 0.05


def test_a_fall_is_an_event_and_the_run_goes_on():
    sim = Simulation(SimConfig(robot="talos", sensors="distal"))
    sim.add_push(Push(link="torso_2_link", point_link=(0, 0, 0), force_world=(400, 0, 0)))
    sim.step(2500)
    assert sim.fallen
    kinds = [k for _, k, _ in sim.events]
    assert "fall" in kinds
    m = sim.measurement()
    assert np.all(np.isfinite(m.q)) and np.all(np.isfinite(m.ft))


def test_update_push_keeps_the_id_and_changes_the_force():
    sim = Simulation(SimConfig(robot="talos", mode="floating", sensors="none"))
    pid = sim.add_push(
        Push(link="base_link", point_link=(0, 0, 0), force_world=(5, 0, 0), profile="hold")
    )
    sim.step()
    sim.update_push(pid, force_world=(0, 7, 0))
    sim.step()
    (c,) = [c for c in sim.truth().contacts if c.kind == "push"]
    np.testing.assert_allclose(c.wrench_world[:3], (0, 7, 0))
    sim.remove_push(pid)
    sim.step()
    assert not [c for c in sim.truth().contacts if c.kind == "push"]
    with pytest.raises(KeyError):
        sim.update_push(pid, force_world=(1, 0, 0))


@pytest.mark.parametrize("stop", ["remove", "clear"])
def test_a_removed_push_stops_acting_at_once(stop):
    sim = Simulation(SimConfig(robot="talos", mode="floating", sensors="none"))
    pid = sim.add_push(
        Push(link="base_link", point_link=(0, 0, 0), force_world=(5, 0, 0), profile="hold")
    )
    sim.step(3)
    assert np.abs(sim.data.xfrc_applied).max() > 0
    sim.remove_push(pid) if stop == "remove" else sim.clear_pushes()
    sim.step()
    assert np.abs(sim.data.xfrc_applied).max() == 0
    assert sim.applied_pushes() == ()
    np.testing.assert_allclose(sim.true_tau_ext(), 0.0, atol=1e-12)


def test_noise_is_seeded_split_by_channel_and_delayed():
    noise = NoiseConfig(
        v=ChannelNoise(std=1e-3),
        base_twist=ChannelNoise(),
        ft_force=ChannelNoise(std=1.0),
        ft_torque=ChannelNoise(delay=2),
        tau=ChannelNoise(bias=0.5),
    )
    runs = []
    for _ in range(2):
        sim = Simulation(SimConfig(robot="talos", sensors="distal", noise=noise, seed=4))
        out = []
        for _ in range(4):
            sim.step()
            out.append((sim.measurement(), sim.measurement(noise=False)))
        runs.append(out)
    (m1, c1), (m2, _) = runs[0][-1], runs[1][-1]
    np.testing.assert_array_equal(m1.v, m2.v)  # same seed, same noise
    np.testing.assert_array_equal(m1.v[:6], c1.v[:6])  # clean base twist
    assert 1e-5 < np.abs(m1.v[6:] - c1.v[6:]).max() < 1e-2
    np.testing.assert_allclose(m1.tau - c1.tau, 0.5)
    assert np.abs(m1.ft[:, :3] - c1.ft[:, :3]).max() > 0.01
    clean_two_ticks_ago = runs[0][1][1]
    np.testing.assert_array_equal(m1.ft[:, 3:], clean_two_ticks_ago.ft[:, 3:])
    np.testing.assert_allclose(np.linalg.norm(m1.q[3:7]), 1.0)


def test_realistic_preset_scales():
    n = NoiseConfig.realistic(2.0)
    assert n.tau.std == pytest.approx(1.0) and n.ft_force.std == pytest.approx(2.0)
    assert not n.base_twist.active and n.active


def test_wave_motion_moves_the_arms_and_keeps_standing():
    sim = Simulation(
        SimConfig(robot="talos", sensors="none", motion=MotionConfig(kind="wave", amplitude=0.4))
    )
    i = sim.robot.joint_names.index("arm_left_1_joint")
    sim.step(1)
    start = sim.measurement().q[7 + i]
    sim.step(1500)
    assert not sim.fallen
    assert abs(sim.measurement().q[7 + i] - start) > 0.05


def test_link_frame_push_turns_with_the_link():
    sim = Simulation(SimConfig(robot="talos", mode="floating", sensors="none"))
    # a torque-free spin of the base about z: give it an angular velocity
    sim.data.qvel[5] = 2.0
    pid = sim.add_push(
        Push(
            link="base_link",
            point_link=(0.1, 0, 0),
            force_world=(1.0, 0, 0),
            frame="link",
            profile="hold",
        )
    )
    sim.step(300)
    (c,) = [c for c in sim.truth().contacts if c.kind == "push"]
    R = sim.data.xmat[sim.built.base_body].reshape(3, 3)
    np.testing.assert_allclose(c.wrench_world[:3], R @ np.array([1.0, 0, 0]), atol=1e-9)
    assert abs(R[0, 0] - 1.0) > 0.1  # the base has turned
    assert pid in sim.pushes


@pytest.mark.parametrize("mode", ["standing", "floating", "fixed"])
def test_ray_cast_hits_the_chest_surface(mode):
    # floating mode has nothing to collide with: its geoms keep their collision bits (with
    # none and no explicit pair, MuJoCo's ray found no geom at all)
    sim = Simulation(SimConfig(robot="talos", sensors="none", settle=0.0, mode=mode))
    sim.step()
    expected = sim.surface_point("torso_2_link", (-1.0, 0.0, 0.0))
    link, point = sim.ray_cast(expected + np.array([1.0, 0, 0]), (-1.0, 0.0, 0.0))
    assert link == "torso_2_link"
    np.testing.assert_allclose(point, expected, atol=1e-6)
    assert sim.ray_cast((0, 5, 1), (0, 1, 0)) == (None, None)
