"""Static isolation of many cases: ``python -m estimator.isolate``.

Input (``--in cases.npz``, written e.g. with ``numpy.savez``):

    q              (N, nq)    configurations, Pinocchio order: base position world [m], base
                              quaternion world x y z w (unit), joints [rad] in
                              ``RobotModel.joint_names`` order
    tau_ext        (N, nv)    external generalized force, Pinocchio local convention [N, N m]
    ft             (N, S, 6)  optional F/T readings of the robot at rest (v = 0, a = 0) under
                              gravity: the wrench the parent side applies to the sensor's
                              subtree, sensor frame, moment about the sensor origin [N, N m]
    ft_names       (S,)       required with ``ft``: sensor name of each column (a subset or
                              permutation of the layout's sensors, e.g. left_foot, torso)
    known_contacts (K,)       optional URDF links of end effectors touching the world (every case)
    truth_*, extra_*          optional, ignored (``python -m estimator.ideal --save-cases`` writes
                              truth_links (N, C), truth_point_world (N, C, 3), truth_wrench_world
                              (N, C, 6))

Strings are numpy unicode arrays (``np.array(["left_foot", ...])``); no pickled objects.

Output (``--out estimates.json``): ``{"robot", "layout", "method", "sensors", "cases": [...]}``,
one entry per case in input order: ``Estimate.to_json()`` (``contacts`` with ``link``,
``point_world`` [m], ``wrench_world`` [N, N m] force and moment about the point in world axes,
``method``, ``kind``, ``isolated``, ``segment``; ``detected_links``; ``rank_deficit``;
``ambiguous``; ``message``) plus ``index`` and ``time_ms``. Non-finite numbers are written as
null.

Bad input (missing arrays, wrong shapes, NaN, unknown robot / sensor / link names, an output path
that cannot be written) prints one ``error: ...`` line naming the file, the key and the valid
choices, and exits with code 2. The output is written whole or not at all (Ctrl-C leaves a
previous file as it was, exit code 130).

Example:
    python -m estimator.isolate --robot talos --in cases.npz --out estimates.json --method auto
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._cli import (
    LAYOUT_HELP,
    ROBOT_HELP,
    add_threshold_arguments,
    check_unit_quaternions,
    known_contacts_argument,
    load_robot_checked,
    read_npz,
    require_array,
    robot_for_sensor_names,
    run_cli,
    string_list,
    write_json,
)
from .errors import EstimatorError, unknown_name
from .files import check_output_path
from .friction import Calibration
from .model import RobotModel
from .options import threshold_config
from .pipeline import StaticIsolator
from .types import METHODS, Estimate, EstimatorConfig

CASE_KEYS = ("q", "tau_ext", "ft", "ft_names", "known_contacts")


def load_cases(path: str | Path, robot: RobotModel) -> dict:
    """Read and validate a cases file against ``robot``.

    Returns:
        dict with ``q`` (N, nq), ``tau_ext`` (N, nv), ``ft`` (N, S, 6) or None, ``ft_names``
        list or None, ``known_contacts`` tuple.

    Raises:
        EstimatorError: naming the file and key (missing, wrong shape, non-finite, bad names).
    """
    where = str(path)
    arrays = read_npz(path)
    q = require_array(arrays, "q", where, ("N", robot.nq))
    n = q.shape[0]
    tau_ext = require_array(arrays, "tau_ext", where, (n, robot.nv))
    check_unit_quaternions(q, where)
    ft = ft_names = None
    if "ft" in arrays:
        if "ft_names" not in arrays:
            raise EstimatorError(
                f"{where}: 'ft' needs 'ft_names' (S,) naming each column; valid sensor names "
                f"for this layout: {[s.name for s in robot.sensors]}"
            )
        ft_names = string_list(arrays, "ft_names", where)
        valid = [s.name for s in robot.sensors]
        for name in ft_names:
            if valid and name not in valid:
                raise unknown_name(f"F/T sensor in {where} 'ft_names'", name, valid)
        ft = require_array(arrays, "ft", where, (n, len(ft_names), 6))
    elif "ft_names" in arrays:
        raise EstimatorError(f"{where}: 'ft_names' given without 'ft' (N, S, 6)")
    known: tuple[str, ...] = ()
    if "known_contacts" in arrays:
        known = tuple(string_list(arrays, "known_contacts", where))
        for link in known:
            if not robot.has_link(link):
                raise unknown_name(f"link in {where} 'known_contacts'", link, robot.link_names)
    extra = sorted(
        k for k in set(arrays) - set(CASE_KEYS) if not k.startswith(("truth_", "extra_"))
    )
    if extra:
        raise EstimatorError(
            f"{where}: unexpected arrays {extra}; valid keys: {list(CASE_KEYS)} and any key "
            "starting with truth_ or extra_ (ignored)"
        )
    return {"q": q, "tau_ext": tau_ext, "ft": ft, "ft_names": ft_names, "known_contacts": known}


def isolate_cases(
    robot: RobotModel,
    q: np.ndarray,
    tau_ext: np.ndarray,
    ft: np.ndarray | None = None,
    ft_names: Sequence[str] | None = None,
    *,
    config: EstimatorConfig | None = None,
) -> tuple[RobotModel, list[Estimate], list[float]]:
    """Isolate every case.

    Args:
        robot: the model; when ``ft_names`` differ from ``robot.sensors`` a model with exactly
            those sensors (in that order) is built and returned.
        q: (N, nq), tau_ext: (N, nv), ft: (N, S, 6) as in the module docstring.
        config: estimator settings (``method``, thresholds, ``known_contacts``).

    Returns:
        (robot used, estimates in case order, isolation time of each case [ms]).
    """
    config = config or EstimatorConfig()
    if config.method == "jt":
        ft = None  # joint torques only: the readings are not used
    if ft is not None:
        if ft_names is None:
            raise EstimatorError("ft needs ft_names")
        robot = robot_for_sensor_names(robot, ft_names, "ft_names")
    if config.method == "ft" and ft is None:
        raise EstimatorError(
            "method 'ft' needs F/T readings: add 'ft' (N, S, 6) and 'ft_names' (S,) to the "
            "cases file, or use --method jt / auto"
        )
    if config.method in ("ft", "auto") and ft is not None and not robot.sensors:
        raise EstimatorError("F/T readings given but the layout has no sensors")
    iso = StaticIsolator(robot, config)
    estimates, times = [], []
    for k in range(q.shape[0]):
        t0 = time.perf_counter()
        est = iso(q[k], tau_ext[k], None if ft is None else ft[k])
        times.append(1e3 * (time.perf_counter() - t0))
        estimates.append(est)
    return robot, estimates, times


def _parser() -> argparse.ArgumentParser:
    d = EstimatorConfig()
    p = argparse.ArgumentParser(
        prog="python -m estimator.isolate",
        description="Static contact isolation of many cases (q, tau_ext, optional F/T).",
    )
    p.add_argument("--robot", required=True, help=ROBOT_HELP)
    p.add_argument("--in", dest="inp", required=True, metavar="CASES.npz")
    p.add_argument("--out", required=True, metavar="ESTIMATES.json")
    p.add_argument("--method", default="auto", help=f"one of {METHODS} (default auto)")
    p.add_argument("--layout", default=None, help=LAYOUT_HELP)
    add_threshold_arguments(p, d)
    p.add_argument(
        "--known-contacts",
        default=None,
        help="comma-separated end-effector links (overrides the file's known_contacts)",
    )
    p.add_argument("--calibration", default=None, metavar="CAL.toml", help="estimator.calibrate")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry; returns the exit code."""
    args = _parser().parse_args(argv)
    check_output_path(args.out, what="--out", make_parents=True)  # before the work
    if args.method not in METHODS:
        raise unknown_name("method (--method)", args.method, METHODS)
    robot = load_robot_checked(args.robot, args.layout)
    cases = load_cases(args.inp, robot)
    known = cases["known_contacts"]
    if args.known_contacts is not None:
        known = known_contacts_argument(args.known_contacts, robot)
    if args.calibration:  # at rest: only the offsets (tau_ext = M a + n - tau_meas + o_tau)
        cal = Calibration.load(args.calibration, robot)
        cases["tau_ext"] = cases["tau_ext"] + np.r_[np.zeros(6), cal.joint_offset]
        if cases["ft"] is not None:
            cases["ft"] = cases["ft"] - cal.ft_offset_for(cases["ft_names"])
    config = threshold_config(
        joint=args.joint_threshold,
        force=args.force_threshold,
        moment=args.moment_threshold,
        method=args.method,
        known_contacts=known,
    )
    used, estimates, times = isolate_cases(
        robot, cases["q"], cases["tau_ext"], cases["ft"], cases["ft_names"], config=config
    )
    out_cases = []
    for k, (est, ms) in enumerate(zip(estimates, times, strict=True)):
        entry = est.to_json()
        entry["index"] = k
        entry["time_ms"] = ms
        out_cases.append(entry)
    write_json(
        args.out,
        {
            "robot": used.name,
            "layout": args.layout or robot.robot_file.default_layout,
            "method": args.method,
            "sensors": [s.name for s in used.sensors] if cases["ft"] is not None else [],
            "known_contacts": list(known),
            "cases": out_cases,
        },
    )
    n = len(estimates)
    detected = sum(e.detected for e in estimates)
    isolated = sum(bool(e.contacts) and all(c.isolated for c in e.contacts) for e in estimates)
    mean_ms = float(np.mean(times)) if times else 0.0
    print(
        f"{n} cases: {detected} detected, {isolated} fully isolated, "
        f"{sum(e.ambiguous for e in estimates)} ambiguous; {mean_ms:.3f} ms per case -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
