import numpy as np
import pytest

from estimator import (
    Estimator,
    EstimatorConfig,
    EstimatorError,
    FTSensorSpec,
    Measurement,
    StaticIsolator,
    load_robot,
)


def _meas(robot, **over):
    m = dict(
        t=0.0,
        q=robot.nominal_configuration(),
        v=np.zeros(robot.nv),
        tau=np.zeros(robot.nj),
        ft=np.zeros((len(robot.sensors), 6)),
    )
    m.update(over)
    return Measurement(**m)


def test_unknown_robot_lists_valid_choices():
    with pytest.raises(EstimatorError, match="talos"):
        load_robot("atlas")


def test_unknown_layout_and_sensor_link_list_valid_choices():
    with pytest.raises(EstimatorError, match="distal.*none.*paper"):
        load_robot("talos", sensors="everywhere")
    with pytest.raises(EstimatorError, match="unknown link 'arm_left_9_link'.*arm_left_1_link"):
        load_robot("talos", sensors=[FTSensorSpec(name="x", link="arm_left_9_link")])


def test_unknown_sensor_method_and_known_contact_names(talos_paper):
    with pytest.raises(EstimatorError, match="F/T sensor 'elbow'.*left_foot"):
        talos_paper.sensor("elbow")
    with pytest.raises(EstimatorError, match="method 'magic'.*auto.*ft.*jt"):
        Estimator(talos_paper, EstimatorConfig(method="magic"))
    with pytest.raises(EstimatorError, match="known_contacts"):
        Estimator(talos_paper, EstimatorConfig(known_contacts=("hand",)))


def test_unstable_observer_gain_is_rejected(talos_paper):
    with pytest.raises(EstimatorError, match="below 1"):
        Estimator(talos_paper, EstimatorConfig(observer_gain=2000.0, dt=1e-3))


def test_wrong_shapes_name_the_array_and_expected_shape(talos_paper):
    est = Estimator(talos_paper)
    with pytest.raises(EstimatorError, match=r"q must have shape \(39,\)"):
        est.step(_meas(talos_paper, q=np.zeros(38)))
    with pytest.raises(EstimatorError, match=r"ft must have shape \(9, 6\)"):
        est.step(_meas(talos_paper, ft=np.zeros((8, 6))))
    iso = StaticIsolator(talos_paper)
    with pytest.raises(EstimatorError, match="tau_ext"):
        iso(talos_paper.nominal_configuration(), np.zeros(5))


def test_non_finite_sample_is_invalid_and_observer_stays_usable(talos_paper):
    est = Estimator(talos_paper, EstimatorConfig(method="jt"))
    first = est.step(_meas(talos_paper, t=0.0))
    assert not first.valid and "first sample" in first.message  # finite difference needs two
    for k in range(1, 3):
        assert est.step(_meas(talos_paper, t=k * 1e-3)).valid
    v_bad = np.zeros(talos_paper.nv)
    v_bad[10] = np.nan
    bad = est.step(_meas(talos_paper, t=3e-3, v=v_bad))
    assert not bad.valid and "non-finite" in bad.message
    assert np.all(np.isfinite(est.observer.r))
    ok = est.step(_meas(talos_paper, t=4e-3))
    assert ok.valid and np.all(np.isfinite(ok.tau_ext))
    inf_ft = np.full((len(talos_paper.sensors), 6), np.inf)
    assert not est.step(_meas(talos_paper, t=5e-3, ft=inf_ft)).valid


def test_static_entry_rejects_nan(talos_paper):
    iso = StaticIsolator(talos_paper)
    tau = np.zeros(talos_paper.nv)
    tau[0] = np.nan
    with pytest.raises(EstimatorError, match="finite"):
        iso(talos_paper.nominal_configuration(), tau)


def test_urdf_without_collision_geometry_is_rejected(tmp_path):
    urdf = tmp_path / "bare.urdf"
    urdf.write_text(
        """<robot name="bare">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1"
    iyz="0" izz="1"/></inertial></link>
  <link name="arm"><inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1"
    iyz="0" izz="1"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"""
    )
    with pytest.raises(EstimatorError, match="no <collision> geometry"):
        load_robot(str(urdf), sensors="none")
    with pytest.raises(EstimatorError, match="valid choices"):
        load_robot(str(tmp_path / "missing.urdf"))


def test_links_without_geometry_are_known(talos_paper):
    assert "left_sole_link" in talos_paper.collision.links_without_geometry
    assert "arm_left_4_link" not in talos_paper.collision.links_without_geometry
