"""Pure UI decision logic of the app: no browser, no server, no simulation."""

import math

import numpy as np
import pytest
import trimesh

from app.interaction import (
    AIM_TILT_RAD,
    HOLD_DEFAULT_S,
    LIMITS,
    TAP_DURATION_S,
    ForceRanges,
    PushSettings,
    clamp,
    click_push,
    drag_force,
    duration_for,
    invalid_choices,
    pick_hit,
    push_direction,
)
from app.metrics import score_push
from app.picking import nearest_surface_point, pick, ray_triangles, surface_normal_at_hit

LINKS = frozenset({"arm_left_4_link", "base_link"})


def test_click_pushes_along_the_view_ray_when_asked_with_the_panel_magnitude():
    s = PushSettings(magnitude_n=50.0, aim="view ray", duration_mode="tap")
    cmd = click_push("arm_left_4_link", (0.1, 0.3, 1.0), (0.0, -2.0, 0.0), s, LINKS)
    assert cmd is not None
    assert cmd.link == "arm_left_4_link"
    assert cmd.point_world == (0.1, 0.3, 1.0)
    np.testing.assert_allclose(cmd.force_world, (0.0, -50.0, 0.0))
    assert cmd.duration_s == TAP_DURATION_S


@pytest.mark.parametrize(
    "normal_out",
    [(0.0, 1.0, 0.0), (0.0, 0.8, 0.6), (0.7, 0.7, 0.0), (0.0, 0.05, -1.0), None],
)
def test_a_visible_click_push_is_tilted_off_the_view_ray_and_still_presses_into_the_surface(
    normal_out,
):
    ray = np.array([0.0, -1.0, 0.0])  # the camera looks along -y at a face whose normal is +y
    cmd = click_push("base_link", (0, 0, 1), ray, PushSettings(magnitude_n=40.0), LINKS, normal_out)
    f = np.asarray(cmd.force_world)
    assert np.linalg.norm(f) == pytest.approx(40.0)
    u = f / 40.0
    # seen from the camera: sin(45 deg) of the arrow's length lies across the view
    assert np.degrees(np.arccos(u @ ray)) == pytest.approx(np.degrees(AIM_TILT_RAD))
    if normal_out is not None:
        n_in = -np.asarray(normal_out) / np.linalg.norm(normal_out)
        if n_in @ ray < 0:
            n_in = -n_in
        assert u @ n_in >= np.cos(np.radians(45.0)) - 1e-12  # a push, not a pull or a graze
    assert cmd.duration_s == HOLD_DEFAULT_S  # the default lasts long enough to be seen


def test_a_push_along_the_surface_normal_presses_straight_in():
    d = push_direction((0, -1, 0), (0.0, 0.6, 0.8), "surface normal")
    np.testing.assert_allclose(d, (0.0, -0.6, -0.8))


def test_forces_scale_with_the_robot_weight_and_the_caps_hold():
    talos, g1 = ForceRanges.for_weight(885.6), ForceRanges.for_weight(325.0)
    assert talos.click_default_n > 2 * g1.click_default_n
    for r in (talos, g1):
        assert r.click_default_n < r.click_max_n
        assert r.drag_gain_n_per_m * 0.3 == pytest.approx(r.click_default_n, rel=0.05)
        capped = r.capped(PushSettings(magnitude_n=1e6, drag_max_n=1e6))
        assert capped.magnitude_n == r.click_max_n and capped.drag_max_n == r.drag_max_n
        assert r.settings().magnitude_n == r.click_default_n


def test_unknown_choices_are_named_and_fall_back_to_the_defaults():
    bad = PushSettings(duration_mode="forever", profile="bogus", aim="sideways")
    msgs = invalid_choices(bad)
    assert len(msgs) == 3 and any("'bogus'" in m and "half_sine" in m for m in msgs)
    ok = bad.clamped()
    assert (ok.duration_mode, ok.profile, ok.aim) == ("hold", "step", "visible")
    assert invalid_choices(PushSettings()) == []


@pytest.mark.parametrize(
    "link, point, ray",
    [
        (None, (0, 0, 0), (0, 0, -1)),  # floor or sky: nothing hit
        ("floor", (0, 0, 0), (0, 0, -1)),  # not a robot link
        ("base_link", None, (0, 0, -1)),  # no hit point
        ("base_link", (0, 0, 1), (0, 0, 0)),  # degenerate ray
        ("base_link", (0, 0, 1), (math.nan, 0, 1)),
        ("base_link", (math.inf, 0, 1), (0, 0, 1)),
    ],
)
def test_clicks_that_hit_nothing_pushable_do_nothing(link, point, ray):
    assert click_push(link, point, ray, PushSettings(), LINKS) is None


def test_zero_magnitude_click_does_nothing_and_huge_magnitude_is_clamped():
    assert (
        click_push("base_link", (0, 0, 1), (1, 0, 0), PushSettings(magnitude_n=0.0), LINKS) is None
    )
    cmd = click_push("base_link", (0, 0, 1), (1, 0, 0), PushSettings(magnitude_n=1e9), LINKS)
    assert np.linalg.norm(cmd.force_world) == pytest.approx(LIMITS["magnitude_n"][1])


def test_duration_modes_tap_hold_and_until_cleared():
    assert duration_for(PushSettings(duration_mode="tap")) == TAP_DURATION_S
    assert duration_for(PushSettings(duration_mode="hold", hold_s=3.0)) == 3.0
    assert duration_for(PushSettings(duration_mode="until cleared")) is None
    assert duration_for(PushSettings(duration_mode="bogus")) == HOLD_DEFAULT_S
    assert duration_for(PushSettings(duration_mode="hold", hold_s=-5)) == LIMITS["hold_s"][0]


def test_drag_force_points_along_the_drag_and_grows_with_its_length_up_to_the_cap():
    s = PushSettings(drag_gain_n_per_m=300.0, drag_max_n=300.0)
    f1 = drag_force((0, 0, 1), (0.1, 0, 1), s)
    f2 = drag_force((0, 0, 1), (0.2, 0, 1), s)
    np.testing.assert_allclose(f1, (30.0, 0, 0), atol=1e-9)
    np.testing.assert_allclose(f2, 2 * f1, atol=1e-9)
    far = drag_force((0, 0, 1), (0, 5.0, 1), s)
    assert np.linalg.norm(far) == pytest.approx(300.0)
    assert far[1] > 0 and abs(far[0]) < 1e-12
    np.testing.assert_array_equal(drag_force((0, 0, 1), (np.nan, 0, 1), s), np.zeros(3))


@pytest.mark.parametrize(
    "name, value, expected",
    [
        ("speed", 5.0, 1.0),
        ("speed", 0.0, 0.05),
        ("observer_gain", math.nan, 1.0),
        ("observer_gain", math.inf, 900.0),
        ("observer_gain", "abc", 1.0),
        ("magnitude_n", -3, 0.0),
        ("noise_scale", 2.5, 2.5),
    ],
)
def test_out_of_range_inputs_are_clamped(name, value, expected):
    assert clamp(name, value) == expected


def test_ray_hit_on_collision_geometry_wins_over_the_clicked_visual_mesh():
    link, p = pick_hit("arm_left_3_link", "arm_left_4_link", (1, 2, 3), (9, 9, 9))
    assert link == "arm_left_4_link" and tuple(p) == (1, 2, 3)
    link, p = pick_hit("arm_left_3_link", None, None, (9, 9, 9))
    assert link == "arm_left_3_link" and tuple(p) == (9, 9, 9)
    assert pick_hit(None, None, None, None) == (None, None)


def test_ray_picking_finds_the_nearest_posed_mesh_and_the_exact_surface_point():
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    near = np.eye(4)
    near[:3, 3] = (1.0, 0.0, 0.0)
    far = np.eye(4)
    far[:3, 3] = (2.0, 0.0, 0.0)
    link, p = pick({"a": box, "b": box}, {"a": far, "b": near}, (0, 0, 0), (1, 0, 0))
    assert link == "b"
    np.testing.assert_allclose(p, (0.9, 0.0, 0.0), atol=1e-9)
    assert pick({"a": box}, {"a": near}, (0, 0, 0), (-1, 0, 0)) == (None, None)
    s = ray_triangles(np.zeros(3), np.array([1.0, 0, 0]), np.asarray(box.triangles) + (1, 0, 0))
    np.testing.assert_allclose(np.sort(s), [0.9, 0.9, 1.1, 1.1], atol=1e-9)  # 2 tris per face
    graze = nearest_surface_point(box, near, (0, 0.3, 0), (1, 0, 0))
    assert graze[1] == pytest.approx(0.1) and box.bounds[0][0] <= graze[0] - 1.0 <= 0.1
    np.testing.assert_allclose(surface_normal_at_hit(box, near, (0, 0, 0), (1, 0, 0)), (-1, 0, 0))
    inside_out = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    np.testing.assert_allclose(
        surface_normal_at_hit(inside_out, near, (0, 0.05, 0), (1, 0, 0)), (-1, 0, 0)
    )
    assert surface_normal_at_hit(box, near, (0, 0, 0), (-1, 0, 0)) is None


def test_chains_partition_the_generalized_velocity_of_talos(talos_paper):
    from app.simloop import chain_v_indices

    chains = chain_v_indices(talos_paper)
    allidx = np.sort(np.concatenate(list(chains.values())))
    np.testing.assert_array_equal(allidx, np.arange(talos_paper.nv))
    assert set(chains) == set(talos_paper.chains)


class _Robot:
    def link_joint_id(self, link):
        return {"wrist_left_ft_link": 7, "arm_left_7_link": 7, "arm_left_4_link": 4}[link]


class _C:
    def __init__(self, link, p, f, isolated=True):
        self.link, self.point_world, self.isolated = link, np.asarray(p, float), isolated
        self.wrench_world = np.r_[f, 0, 0, 0]
        self.kind, self.body_joint = "collision", _Robot().link_joint_id(link)


class _E:
    def __init__(self, contacts):
        self.contacts, self.detected = contacts, True


def test_metrics_compare_by_rigid_body_and_report_errors_in_mm_and_percent():
    est = _E([_C("arm_left_7_link", (0.01, 0, 1), (0, 0, -55.0))])
    s = score_push(_Robot(), "wrist_left_ft_link", (0, 0, 1), (0, 0, -50.0), est, 0.004)
    assert s.link_ok and s.isolated
    assert s.position_error_mm == pytest.approx(10.0)
    assert s.force_error_pct == pytest.approx(10.0)
    assert s.detection_delay_ms == pytest.approx(4.0)
    wrong = score_push(_Robot(), "arm_left_4_link", (0, 0, 1), (0, 0, -50.0), est, None)
    # matched on another body (estimator.scoring): a wrong link, its point still measured
    assert not wrong.link_ok and wrong.link_est == "arm_left_7_link" and wrong.detected
    assert wrong.position_error_mm == pytest.approx(10.0)
    unsure = score_push(
        _Robot(),
        "arm_left_7_link",
        (0, 0, 1),
        (0, 0, -50),
        _E([_C("arm_left_7_link", (np.nan,) * 3, (0, 0, -50), False)]),
        None,
    )
    assert unsure.link_ok and not unsure.isolated and unsure.position_error_mm is None


def test_force_arrows_end_at_the_point_unless_that_puts_the_tail_under_the_floor():
    from app.view import MAX_ARROW_M, arrow_segments

    push = arrow_segments([(0, 0, 1.0)], [(0, -50.0, 0)], 0.003, head_at_point=True)[0]
    np.testing.assert_allclose(push, [(0, 0.15, 1.0), (0, 0, 1.0)])
    sole = arrow_segments([(0, 0, 0.0)], [(0, 0, 100.0)], 0.003, head_at_point=True)[0]
    np.testing.assert_allclose(sole, [(0, 0, 0.0), (0, 0, 0.3)])  # ground reaction: from the sole
    huge = arrow_segments([(0, 0, 1.0)], [(1000.0, 0, 0)], 0.003, head_at_point=False)[0]
    assert np.linalg.norm(huge[1] - huge[0]) == pytest.approx(MAX_ARROW_M)


def test_segment_wrenches_are_paired_with_sensor_names_in_sensor_order():
    from app.view import segment_wrenches
    from estimator.types import Estimate

    est = Estimate(
        t=0.0,
        segment_wrench_sensor=np.arange(12.0).reshape(2, 6),
        sensor_motion_world=np.stack([np.eye(6), np.eye(6)]),
    )
    pairs = segment_wrenches(est, ["left_foot", "right_foot"])
    assert [n for n, _ in pairs] == ["left_foot", "right_foot"]
    np.testing.assert_array_equal(pairs[1][1], np.arange(6.0, 12.0))
    assert segment_wrenches(None, ["a"]) == []


@pytest.mark.parametrize(
    "rpy", [(0, 0, 0), (0.3, -0.2, 1.0), (3.1, 0.1, -2.9), (0, np.pi, 0), (1.5, 1.4, 0)]
)
def test_drawn_orientation_matches_the_rotation_matrix(rpy):
    import pinocchio as pin
    import viser.transforms as vtf

    from app.view import wxyz_of

    R = pin.rpy.rpyToMatrix(*rpy)
    np.testing.assert_allclose(vtf.SO3(wxyz_of(R)).as_matrix(), R, atol=1e-12)


def test_estimator_settings_follow_the_panel_gain_thresholds_and_noise():
    from app.backend import BackendConfig, estimator_config

    clean = estimator_config(BackendConfig(observer_gain=300.0, threshold_scale=2.0))
    assert clean.observer_gain == 300.0 and not clean.adaptive_thresholds
    assert clean.base_force_threshold == pytest.approx(
        2.0 * estimator_config(BackendConfig()).base_force_threshold
    )
    noisy = estimator_config(BackendConfig(noise_scale=1.0))
    assert noisy.adaptive_thresholds and noisy.wrench_filter_time > 0.0


def _estimate(contacts, detected=True):
    from estimator.types import ContactEstimate, Estimate

    return Estimate(
        t=0.0,
        detected=detected,
        contacts=[
            ContactEstimate(
                link=link,
                point_world=np.zeros(3),
                wrench_world=np.r_[f, 0, 0, 0],
                method="ft",
                kind=kind,
                isolated=True,
                segment="root",
                body_joint=1,
            )
            for link, kind, f in contacts
        ],
    )


def test_feet_standing_on_the_floor_are_not_a_collision_anywhere_on_the_page():
    from app.status import collision_detected, collision_force_n, estimates_markdown, status_line

    rest = _estimate(
        [
            ("left_sole_link", "end_effector", (0, 0, 440)),
            ("right_sole_link", "end_effector", (0, 0, 445)),
        ]
    )
    assert not collision_detected(rest) and collision_force_n(rest) == 0.0
    assert status_line(rest) == "no collision detected"
    assert estimates_markdown(rest).startswith("**no collision detected**")
    pushed = _estimate(
        [
            ("torso_2_link", "collision", (0, 30, 40)),
            ("left_sole_link", "end_effector", (0, 0, 440)),
        ]
    )
    assert collision_detected(pushed) and collision_force_n(pushed) == pytest.approx(50.0)
    assert status_line(pushed) == "collision detected on torso_2_link"


def test_the_3d_label_says_what_the_panel_says():
    import types

    from app.status import estimates_markdown
    from app.view import status_text

    for est in (
        None,
        _estimate([("left_sole_link", "end_effector", (0, 0, 440))]),
        _estimate([("arm_left_4_link", "collision", (5, 0, 0))]),
    ):
        frame = types.SimpleNamespace(estimate=est, scores=[])
        first = status_text(frame).splitlines()[0]
        assert estimates_markdown(est).splitlines()[0].strip() == f"**{first}**"


def test_arrow_meshes_are_closed_surfaces_along_their_segments():
    from app.view import arrow_mesh

    v, f = arrow_mesh(np.array([[(0, 0, 0), (0, 0, 1.0)]]), 0.02, 0.05, 0.1, ball_radius=0.03)
    assert v.dtype == np.float32 and f.dtype == np.uint32 and f.max() < len(v)
    assert v[:, 2].min() == pytest.approx(0.0) and v[:, 2].max() == pytest.approx(1.03, abs=1e-6)
    arrow_only = trimesh.Trimesh(*arrow_mesh(np.array([[(0, 0, 0), (1.0, 0, 0)]]), 0.02, 0.05, 0.1))
    assert arrow_only.is_watertight
    v0, f0 = arrow_mesh(np.zeros((0, 2, 3)), 0.02, 0.05, 0.1)
    assert len(f0) == 1  # a placeholder triangle, drawn hidden


def _guess_or_isolated(guess: bool, spread: float = 0.12):
    from estimator.types import ContactEstimate, Estimate

    c = ContactEstimate(
        link="leg_left_3_link",
        point_world=np.array([0.05, 0.1, 0.6]),
        wrench_world=np.r_[-40.0, 0, 0, 0, 0, 0],
        method="jt",
        kind="unisolated" if guess else "collision",
        isolated=not guess,
        segment="root",
        body_joint=3,
        guess=guess,
        spread=spread if guess else math.nan,
        alternatives=("leg_left_4_link", "left_sole_link") if guess else (),
    )
    return Estimate(t=0.0, detected=True, contacts=[c], ambiguous=guess, rank_deficit=int(guess))


def _draw_headless(est):
    """Draw one frame with this estimate into a real (browserless) viser scene; the overlay
    handles by key."""
    import contextlib
    import io
    import random
    import types

    import viser

    from app.view import SceneView

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(
            host="127.0.0.1", port=random.randint(20000, 60000), verbose=False
        )
    try:
        view = SceneView(server)
        view.layers.labels = True
        frame = types.SimpleNamespace(
            estimate=est,
            link_poses_world={"base_link": np.eye(4)},
            env=[],
            true_contacts=[],
            sensors_world={},
            pushes=[],
            settings=types.SimpleNamespace(drag_max_n=100.0),
            last_ended=None,
            t=0.0,
            scores=[],
        )
        view.draw(frame)
        return dict(view._overlays), {k: h.text for k, h in view._labels.items() if h.visible}
    finally:
        server.stop()


def test_a_best_guess_is_drawn_as_a_translucent_ball_of_its_spread_not_as_an_isolation():
    from app.status import estimates_markdown
    from app.view import GUESS_OPACITY, Layers, estimate_marks

    est = _guess_or_isolated(True, spread=0.12)
    marks = estimate_marks(est, Layers())
    assert len(marks.solid_points) == 0 and len(marks.solid_arrows) == 0
    np.testing.assert_allclose(marks.guess_centers, [[0.05, 0.1, 0.6]])
    np.testing.assert_allclose(marks.guess_radii, [0.12])
    assert len(marks.guess_arrows) == 1
    np.testing.assert_allclose(marks.guess_arrows[0, 1], [0.05, 0.1, 0.6])  # presses on it

    overlays, labels = _draw_headless(est)
    ball = overlays["estimate/guess_regions"]
    assert ball.visible and ball.opacity == pytest.approx(GUESS_OPACITY)
    v = np.asarray(ball.vertices)
    dist = np.linalg.norm(v - [0.05, 0.1, 0.6], axis=1)
    np.testing.assert_allclose(dist, 0.12, rtol=1e-5)  # a ball of radius spread at the guess
    assert overlays["estimate/guess_arrows"].visible
    assert overlays["estimate/guess_arrows"].opacity < 1.0
    assert not overlays["estimate/points"].visible and not overlays["estimate/arrows"].visible

    words = (
        "best guess on leg_left_3_link (± 12 cm; could also be: leg_left_4_link, left_sole_link)"
    )
    assert words in estimates_markdown(est)
    assert any(t.startswith(words) for t in labels.values())


def test_an_isolated_contact_is_drawn_solid_with_no_guess_ball_and_no_guess_words():
    from app.status import estimates_markdown
    from app.view import Layers, estimate_marks

    est = _guess_or_isolated(False)
    marks = estimate_marks(est, Layers())
    assert len(marks.solid_points) == 1 and len(marks.guess_centers) == 0
    overlays, labels = _draw_headless(est)
    assert overlays["estimate/points"].visible and overlays["estimate/arrows"].visible
    assert not overlays["estimate/guess_regions"].visible
    assert not overlays["estimate/guess_arrows"].visible
    assert "best guess" not in estimates_markdown(est)
    assert not any("best guess" in t for t in labels.values())


@pytest.mark.parametrize(
    "spread, expected", [(math.nan, 0.4 * 0.6), (5.0, 0.4 * 0.6), (0.001, 0.03), (0.1, 0.1)]
)
def test_a_guess_ball_radius_is_its_spread_clamped_to_a_visible_range(spread, expected):
    from app.status import guess_label
    from app.view import guess_radius_m

    assert guess_radius_m(spread, 0.6) == pytest.approx(expected)
    text = guess_label(_guess_or_isolated(True, spread).contacts[0])
    assert ("± ? cm" in text) == math.isnan(spread)


def test_end_effector_loads_are_drawn_on_their_own_layer_which_is_off_by_default():
    import dataclasses

    from app.view import Layers, estimate_marks

    est = _guess_or_isolated(False)
    foot = dataclasses.replace(
        est.contacts[0],
        link="left_sole_link",
        point_world=np.array([0.0, 0.1, 0.0]),
        wrench_world=np.r_[0.0, 0, 450.0, 0, 0, 0],
        kind="end_effector",
    )
    est = dataclasses.replace(est, contacts=[est.contacts[0], foot])
    assert not Layers().support
    marks = estimate_marks(est, Layers())
    assert len(marks.solid_arrows) == 1 and len(marks.solid_points) == 1  # the push only
    assert len(marks.support_arrows) == 1
    np.testing.assert_allclose(marks.support_arrows[0, 0], [0.0, 0.1, 0.0])  # up from the sole
    assert marks.support_arrows[0, 1, 2] > 0.0
    overlays, _ = _draw_headless(est)
    assert overlays["estimate/arrows"].visible
    assert not overlays["support/estimate"].visible
