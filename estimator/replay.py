"""Replay a measurement log through the streaming estimator: ``python -m estimator.replay``.

Measurement-log format (one ``.npz`` file; write it with ``save_log``, read it with ``load_log``):

    key        shape       dtype    meaning
    t          (N,)        float    sample times [s], finite, strictly increasing
    q          (N, nq)     float    configuration, Pinocchio order: base position in world [m],
                                    base orientation as a world quaternion x y z w, joint
                                    positions [rad] in ``RobotModel.joint_names`` order
                                    (nq = 7 + nj)
    v          (N, nv)     float    velocity, Pinocchio LOCAL convention: base linear velocity in
                                    the base frame [m/s], base angular velocity in the base frame
                                    [rad/s], joint velocities [rad/s] (nv = 6 + nj)
    tau        (N, nj)     float    measured joint (motor) torques applied from t[k] on [N m]
    ft         (N, S, 6)   float    optional F/T readings: the wrench the parent side applies to
                                    the sensor's subtree, in the sensor frame, moment about the
                                    sensor origin [fx fy fz mx my mz] [N, N m]
    ft_names   (S,)        str      required with ``ft``: the sensor of each column (names of the
                                    layout's sensors, e.g. left_foot, right_hand, torso; a subset
                                    or any order is fine)
    robot      ()          str      "talos", "g1" or a URDF path
    layout     ()          str      F/T layout the readings belong to: "none", "distal", "paper"
    dt         ()          float    nominal sample time [s] (the observer uses the actual
                                    differences of ``t``)
    truth_*    any         any      optional ground truth (e.g. ``truth_tau_ext`` (N, nv)),
                                    carried along, ignored by the estimator
    extra_*    any         any      optional anything else, ignored

Strings are numpy unicode arrays (no pickled objects). A sample whose q, v, tau or ft holds NaN or
inf, or a value beyond 1e6 (SI units), is kept: the estimator reports it ``valid: false`` and
continues with the next one (``estimator.guard``).

The output is written to a temporary file and renamed (``estimator.files.atomic_write``): on an
error or Ctrl-C a previous output file is left as it was; the output path is checked before the
work starts.

Output (``--out estimates.json``): ``{"robot", "layout", "method", "dt", "gain", "summary",
"samples"}``. ``samples`` holds ``Estimate.to_json()`` per sample (``t``, ``valid``,
``detected``, ``contacts`` with ``link``, ``point_world`` [m], ``wrench_world`` (force, moment
about the point, world axes) [N, N m], ``detected_links``, ``rank_deficit``, ``ambiguous``,
``message``) plus ``index`` and ``time_ms``; with ``--detected-only`` only detected samples.
``summary`` has ``samples``, ``valid_samples``, ``invalid_reasons`` (the ten most frequent
messages of invalid samples -> count), ``detected_samples``, ``first_detection_t``,
``detected_links`` (link -> number of samples), ``first_detection_t_by_link``,
``mean_time_ms``, ``median_time_ms``, ``p99_time_ms``, ``max_time_ms`` (``Estimator.step`` only).
Non-finite numbers are written as null.

Example:
    python -m estimator.replay run.npz --robot talos --out estimates.json --gain 500
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._cli import (
    ROBOT_HELP,
    add_threshold_arguments,
    known_contacts_argument,
    load_robot_checked,
    read_npz,
    require_array,
    robot_for_sensor_names,
    run_cli,
    same_robot,
    string_list,
    string_scalar,
    write_json,
)
from .errors import EstimatorError, unknown_name
from .files import atomic_write, check_output_path
from .friction import Calibration
from .model import LAYOUTS, RobotModel
from .options import threshold_config
from .pipeline import Estimator
from .types import ACCELERATION_SOURCES, METHODS, EstimatorConfig, Measurement

LOG_KEYS = ("t", "q", "v", "tau", "ft", "ft_names", "robot", "layout", "dt")
EXTRA_PREFIXES = ("truth_", "extra_")


@dataclass(kw_only=True)
class MeasurementLog:
    """A validated measurement log (see the module docstring for shapes and units)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    robot: str
    layout: str
    dt: float
    ft: np.ndarray | None = None
    ft_names: list[str] | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def measurement(self, k: int) -> Measurement:
        """Sample k as an ``estimator.Measurement``."""
        return Measurement(
            t=float(self.t[k]),
            q=self.q[k],
            v=self.v[k],
            tau=self.tau[k],
            ft=None if self.ft is None else self.ft[k],
        )

    def measurements(self) -> Iterator[Measurement]:
        """Every sample in order."""
        for k in range(len(self)):
            yield self.measurement(k)


def _validate(arrays: Mapping[str, np.ndarray], where: str, robot: RobotModel | None):
    unknown = [
        k for k in arrays if k not in LOG_KEYS and not any(k.startswith(p) for p in EXTRA_PREFIXES)
    ]
    if unknown:
        raise EstimatorError(
            f"{where}: unexpected keys {sorted(unknown)}; valid keys: {list(LOG_KEYS)} and "
            f"any key starting with {list(EXTRA_PREFIXES)}"
        )
    for key in ("robot", "layout", "dt"):
        if key not in arrays:
            raise EstimatorError(f"{where}: missing key {key!r}; a log holds {list(LOG_KEYS)}")
    t = require_array(arrays, "t", where, ("N",))
    n = t.shape[0]
    if n < 1:
        raise EstimatorError(f"{where}: 't' is empty; a log needs at least one sample")
    if n > 1 and not np.all(np.diff(t) > 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise EstimatorError(
            f"{where}: 't' must be strictly increasing; t[{k}] = {t[k]} >= t[{k + 1}] = {t[k + 1]}"
        )
    robot_name = string_scalar(arrays, "robot", where)
    layout = string_scalar(arrays, "layout", where)
    valid_layouts = sorted(set(LAYOUTS) | set(robot.layouts if robot is not None else ()))
    if layout not in valid_layouts:
        raise unknown_name(f"layout in {where} 'layout'", layout, valid_layouts)
    dt_arr = require_array(arrays, "dt", where, ())
    dt = float(dt_arr)
    if not dt > 0:
        raise EstimatorError(f"{where}: 'dt' must be a positive sample time [s], got {dt}")
    if robot is not None:
        nq, nv, nj = robot.nq, robot.nv, robot.nj
        q = require_array(arrays, "q", where, (n, nq), finite=False)
    else:
        q = require_array(arrays, "q", where, (n, "nq"), finite=False)
        nq = q.shape[1]
        nj = nq - 7
        nv = nj + 6
        if nj < 0:
            raise EstimatorError(f"{where}: 'q' has {nq} columns; a free-flyer q has 7 + nj")
    v = require_array(arrays, "v", where, (n, nv), finite=False)
    tau = require_array(arrays, "tau", where, (n, nj), finite=False)
    ft = ft_names = None
    if "ft" in arrays:
        if "ft_names" not in arrays:
            raise EstimatorError(f"{where}: 'ft' (N, S, 6) needs 'ft_names' (S,)")
        ft_names = string_list(arrays, "ft_names", where)
        ft = require_array(arrays, "ft", where, (n, len(ft_names), 6), finite=False)
        if robot is not None:
            valid = [s.name for s in robot.sensors]
            for name in ft_names:
                if valid and name not in valid:
                    raise unknown_name(f"F/T sensor in {where} 'ft_names'", name, valid)
    elif "ft_names" in arrays:
        raise EstimatorError(f"{where}: 'ft_names' given without 'ft' (N, S, 6)")
    extra = {k: np.asarray(a) for k, a in arrays.items() if k not in LOG_KEYS}
    return MeasurementLog(
        t=t,
        q=q,
        v=v,
        tau=tau,
        ft=ft,
        ft_names=ft_names,
        robot=robot_name,
        layout=layout,
        dt=dt,
        extra=extra,
    )


def load_log(path: str | Path, robot: RobotModel | None = None) -> MeasurementLog:
    """Read and validate a measurement log.

    Args:
        robot: when given, shapes are checked against it (nq, nv, nj, sensor names).

    Raises:
        EstimatorError: naming the file, the key and the expected shape.
    """
    return _validate(read_npz(path), str(path), robot)


def save_log(
    path: str | Path,
    *,
    t: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    tau: np.ndarray,
    robot: str,
    layout: str = "paper",
    dt: float | None = None,
    ft: np.ndarray | None = None,
    ft_names: Sequence[str] | None = None,
    extra: Mapping[str, np.ndarray] | None = None,
    robot_model: RobotModel | None = None,
) -> Path:
    """Validate and write a measurement log (compressed .npz).

    Args:
        t, q, v, tau, ft, ft_names, layout, dt: as in the module docstring (``dt`` defaults to
            the median step of ``t``).
        robot: robot name or URDF path recorded in the log.
        extra: optional arrays whose names start with ``truth_`` or ``extra_``.
        robot_model: when given, shapes and sensor names are checked against it.

    Returns:
        The path written.

    Raises:
        EstimatorError: on any inconsistency (nothing is written).
    """
    t = np.asarray(t, dtype=float)
    if dt is None:
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1e-3
    arrays: dict[str, np.ndarray] = {
        "t": t,
        "q": np.asarray(q, dtype=float),
        "v": np.asarray(v, dtype=float),
        "tau": np.asarray(tau, dtype=float),
        "robot": np.array(str(robot)),
        "layout": np.array(str(layout)),
        "dt": np.array(float(dt)),
    }
    if ft is not None:
        arrays["ft"] = np.asarray(ft, dtype=float)
        if ft_names is None:
            raise EstimatorError("save_log: 'ft' needs 'ft_names' (S,)")
    if ft_names is not None:
        arrays["ft_names"] = np.array([str(x) for x in ft_names])
    for k, a in (extra or {}).items():
        arrays[k] = np.asarray(a)
    p = Path(path)
    _validate(arrays, str(p), robot_model)
    check_output_path(p, make_parents=True)
    # a file object keeps numpy from appending ".npz"; written whole or not at all
    with atomic_write(p, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    return p


def replay(
    log: MeasurementLog, robot: RobotModel, config: EstimatorConfig
) -> tuple[RobotModel, list, list[float]]:
    """Run ``Estimator.step`` over every sample.

    Returns:
        (robot used: with exactly the log's sensors, estimates, step time of each sample [ms]).
    """
    ft = log.ft
    if ft is not None and robot.sensors:
        robot = robot_for_sensor_names(robot, log.ft_names, "ft_names")
    elif not robot.sensors:
        ft = None  # layout "none": the readings are not used
    if config.method == "ft" and ft is None:
        raise EstimatorError("method 'ft' needs F/T readings ('ft' and 'ft_names') in the log")
    est = Estimator(robot, config)
    estimates, times = [], []
    for k in range(len(log)):
        m = Measurement(
            t=float(log.t[k]),
            q=log.q[k],
            v=log.v[k],
            tau=log.tau[k],
            ft=None if ft is None else ft[k],
        )
        t0 = time.perf_counter()
        e = est.step(m)
        times.append(1e3 * (time.perf_counter() - t0))
        estimates.append(e)
    return robot, estimates, times


def summarize(estimates, times: list[float]) -> dict:
    """The ``summary`` block of the output."""
    links: dict[str, int] = {}
    first: dict[str, float] = {}
    for e in estimates:
        for link in set(e.detected_links):
            links[link] = links.get(link, 0) + 1
            first.setdefault(link, float(e.t))
    detected = [e for e in estimates if e.valid and e.detected]
    invalid = Counter(e.message for e in estimates if not e.valid)
    arr = np.asarray(times) if times else np.zeros(1)
    return {
        "samples": len(estimates),
        "valid_samples": sum(e.valid for e in estimates),
        "invalid_reasons": dict(invalid.most_common(10)),
        "detected_samples": len(detected),
        "first_detection_t": float(detected[0].t) if detected else None,
        "detected_links": dict(sorted(links.items(), key=lambda kv: -kv[1])),
        "first_detection_t_by_link": first,
        "mean_time_ms": float(arr.mean()),
        "median_time_ms": float(np.median(arr)),
        "p99_time_ms": float(np.percentile(arr, 99)),
        "max_time_ms": float(arr.max()),
    }


def _parser() -> argparse.ArgumentParser:
    d = EstimatorConfig()
    p = argparse.ArgumentParser(
        prog="python -m estimator.replay",
        description="Run the streaming estimator over a measurement log (.npz).",
    )
    p.add_argument("log", metavar="LOG.npz", help="a .npz log, or a ROS 2 bag ([ros] extra)")
    p.add_argument("--map", default=None, help="a bag's map file (robotio.bagmap)")
    p.add_argument("--mcap-out", default=None, help="also write the results as MCAP")
    p.add_argument("--robot", default=None, help=f"{ROBOT_HELP} (default: the log's)")
    p.add_argument("--out", required=True, metavar="ESTIMATES.json")
    p.add_argument("--layout", default=None, help="none, distal, paper (default: the log's)")
    p.add_argument("--gain", type=float, default=d.observer_gain, help="observer gain K_O [1/s]")
    p.add_argument("--method", default="auto", help=f"one of {METHODS} (default auto)")
    p.add_argument("--dt", type=float, default=None, help="sample time [s] (default: the log's)")
    p.add_argument("--acceleration", default=d.acceleration, help=f"one of {ACCELERATION_SOURCES}")
    add_threshold_arguments(p, d)
    p.add_argument("--known-contacts", default="", help="comma-separated end-effector links")
    p.add_argument("--calibration", default=None, metavar="CAL.toml", help="estimator.calibrate")
    p.add_argument(
        "--detected-only", action="store_true", help="write only the samples with a detection"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry; returns the exit code."""
    args = _parser().parse_args(argv)
    check_output_path(args.out, what="--out", make_parents=True)
    if args.mcap_out:
        check_output_path(args.mcap_out, what="--mcap-out")  # before the work, like --out
    if args.method not in METHODS:
        raise unknown_name("method (--method)", args.method, METHODS)
    if args.acceleration not in ACCELERATION_SOURCES:
        raise unknown_name("acceleration (--acceleration)", args.acceleration, ACCELERATION_SOURCES)
    if Path(args.log).suffix.lower() == ".npz":
        arrays = read_npz(args.log)
    else:  # a ROS 2 bag: the optional robotio package (its own clear error without the extra)
        from robotio import bag_to_log_arrays

        arrays = bag_to_log_arrays(
            args.log, robot=args.robot, map_path=args.map, layout=args.layout, dt=args.dt
        )
    for key in ("robot", "layout"):
        if key not in arrays:
            raise EstimatorError(f"{args.log}: missing key {key!r}; a log holds {list(LOG_KEYS)}")
    log_robot = string_scalar(arrays, "robot", args.log)
    if args.robot and not same_robot(args.robot, log_robot):
        raise EstimatorError(
            f"{args.log}: the log was recorded for robot {log_robot!r}, not {args.robot!r}"
        )
    layout = args.layout or string_scalar(arrays, "layout", args.log)
    robot = load_robot_checked(args.robot or log_robot, layout)
    log = _validate(arrays, args.log, robot)
    known = known_contacts_argument(args.known_contacts, robot)
    dt = args.dt if args.dt is not None else log.dt
    config = threshold_config(
        joint=args.joint_threshold,
        force=args.force_threshold,
        moment=args.moment_threshold,
        dt=dt,
        observer_gain=args.gain,
        method=args.method,
        acceleration=args.acceleration,
        known_contacts=known,
        calibration=Calibration.load(args.calibration, robot) if args.calibration else None,
    )
    print(f"{args.log}: replaying {len(log)} samples ...", file=sys.stderr, flush=True)
    used, estimates, times = replay(log, robot, config)
    samples = []
    for k, (e, ms) in enumerate(zip(estimates, times, strict=True)):
        if args.detected_only and not e.detected:
            continue
        entry = e.to_json()
        entry["index"] = k
        entry["time_ms"] = ms
        samples.append(entry)
    summary = summarize(estimates, times)
    if args.mcap_out:
        from robotio import write_replay_mcap

        write_replay_mcap(args.mcap_out, log, used, estimates, config)
    write_json(
        args.out,
        {
            "robot": used.name,
            "layout": layout,
            "method": args.method,
            "dt": dt,
            "gain": args.gain,
            "sensors": [s.name for s in used.sensors],
            "known_contacts": list(known),
            "summary": summary,
            "samples": samples,
        },
    )
    top = ", ".join(f"{k} ({v})" for k, v in list(summary["detected_links"].items())[:5])
    print(
        f"{summary['samples']} samples ({summary['valid_samples']} valid), "
        f"{summary['detected_samples']} with a detection"
        + (f", first at t = {summary['first_detection_t']:.4f} s" if top else "")
        + (f"; links: {top}" if top else "")
        + f"; {summary['mean_time_ms']:.3f} ms per sample (p99 {summary['p99_time_ms']:.3f})"
        + f" -> {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_cli(main))
