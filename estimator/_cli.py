"""Helpers shared by the command-line modules (``ideal``, ``isolate``, ``replay``).

Not part of the public API: input validation that names files and keys, F/T column mapping,
strict JSON output and the exit-code convention (0 ok, 2 bad input, no traceback).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .errors import EstimatorError, unknown_name
from .files import atomic_write, check_output_path, written_files
from .model import FTSensorSpec, RobotModel, load_robot
from .robotfile import robot_file_for

EXIT_BAD_INPUT = 2
ROBOT_HELP = "talos, g1, icub, a ROBOT.toml robot file or a URDF path"
LAYOUT_HELP = "F/T layout: none, distal, paper or one the robot file declares (default: the file's)"


def load_robot_checked(name: str, layout: str | None = None) -> RobotModel:
    """``load_robot`` for a command line: ``--robot`` (built-in name, robot file or URDF) and
    ``--layout`` (a layout of that robot file; None = its default), with the valid choices
    spelled out on a bad value."""
    try:
        robot_file = robot_file_for(name)
    except EstimatorError as exc:
        raise EstimatorError(f"--robot: {exc}") from None
    if layout is not None and layout not in robot_file.layouts:
        raise unknown_name(
            f"sensor layout (--layout) of robot {robot_file.name!r}", layout, robot_file.layouts
        )
    return load_robot(robot_file, sensors=layout)


def same_robot(a: str, b: str) -> bool:
    """Whether two robot arguments (built-in names or paths) name the same robot."""
    try:
        return robot_file_for(a).source == robot_file_for(b).source
    except EstimatorError:
        return str(a).lower() == str(b).lower()


def robot_for_sensor_names(robot: RobotModel, names: Sequence[str], where: str) -> RobotModel:
    """The robot whose ``sensors`` are exactly ``names`` in that order.

    ``names`` must be sensors of ``robot`` (any order, a subset is allowed: the estimator then
    uses only those sensors). Returns ``robot`` itself when the order already matches.

    Raises:
        EstimatorError: unknown or duplicate names, listing the valid ones.
    """
    names = [str(n) for n in names]
    valid = [s.name for s in robot.sensors]
    if names and not valid:
        raise EstimatorError(
            f"{where}: F/T readings given but the sensor layout has none (use --layout paper "
            "or distal)"
        )
    if len(set(names)) != len(names):
        raise EstimatorError(f"{where}: duplicate sensor names in {names}")
    for n in names:
        if n not in valid:
            raise unknown_name(f"F/T sensor in {where}", n, valid)
    if names == valid:
        return robot
    specs = []
    for n in names:
        s = robot.sensor(n)
        specs.append(FTSensorSpec(name=s.name, link=s.link, placement_link=s.placement_link))
    return robot.with_sensors(specs)


def add_threshold_arguments(p, defaults) -> None:
    """``--joint-threshold``, ``--force-threshold``, ``--moment-threshold`` on parser ``p``, with
    the defaults of ``defaults`` (an ``EstimatorConfig``)."""
    p.add_argument(
        "--joint-threshold", type=float, default=defaults.joint_threshold, help="[N m] per joint"
    )
    p.add_argument(
        "--force-threshold",
        type=float,
        default=defaults.base_force_threshold,
        help="[N] on the base force and on each sensor segment's force",
    )
    p.add_argument(
        "--moment-threshold",
        type=float,
        default=defaults.base_moment_threshold,
        help="[N m] on the base moment and on each sensor segment's moment",
    )


def known_contacts_argument(text: str, robot: RobotModel) -> tuple[str, ...]:
    """The links of a comma-separated ``--known-contacts`` value, each checked on ``robot``."""
    known = tuple(x for x in text.split(",") if x)
    for link in known:
        if not robot.has_link(link):
            raise unknown_name("link in --known-contacts", link, robot.link_names)
    return known


def require_array(
    arrays: dict, key: str, where: str, shape: tuple, *, finite: bool = True
) -> np.ndarray:
    """``arrays[key]`` as float with the expected shape (str or None entries: free sizes)."""
    if key not in arrays:
        raise EstimatorError(
            f"{where}: missing array {key!r} (expected shape {_shape_text(shape)}); "
            f"found keys {sorted(arrays)}"
        )
    try:
        a = np.asarray(arrays[key], dtype=float)
    except (TypeError, ValueError):
        raise EstimatorError(
            f"{where}: array {key!r} must be numeric, got dtype {np.asarray(arrays[key]).dtype}"
        ) from None
    if a.ndim != len(shape) or any(
        isinstance(e, int) and e != s for e, s in zip(shape, a.shape, strict=True)
    ):
        raise EstimatorError(
            f"{where}: array {key!r} has shape {a.shape}, expected {_shape_text(shape)}"
        )
    if finite and not np.all(np.isfinite(a)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        raise EstimatorError(f"{where}: array {key!r} contains NaN or inf (first at index {bad})")
    return a


def string_list(arrays: dict, key: str, where: str) -> list[str]:
    """A 1-D array of strings (or a single string) as a list."""
    a = np.asarray(arrays[key])
    if a.dtype.kind not in "US":
        raise EstimatorError(
            f"{where}: {key!r} must be an array of strings (numpy dtype 'U'), got dtype {a.dtype}"
        )
    return [str(x) for x in np.atleast_1d(a).ravel()]


def string_scalar(arrays: dict, key: str, where: str) -> str:
    """A 0-d string array as str."""
    a = np.asarray(arrays[key])
    if a.dtype.kind not in "US" or a.size != 1:
        raise EstimatorError(
            f"{where}: {key!r} must be a single string, got dtype {a.dtype} shape {a.shape}"
        )
    return str(a.reshape(()))


def read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """All arrays of an .npz file (no pickles)."""
    p = Path(path)
    if not p.is_file():
        raise EstimatorError(f"{p}: no such file")
    try:
        with np.load(p, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except ValueError as exc:
        raise EstimatorError(
            f"{p}: cannot read the arrays ({exc}); store strings as numpy 'U' arrays, not objects"
        ) from None
    except Exception as exc:  # zipfile / OSError on a corrupt file
        raise EstimatorError(f"{p}: not a readable .npz file ({exc})") from None


def check_unit_quaternions(q: np.ndarray, where: str) -> None:
    """Rows of q must hold a unit base quaternion (x y z w) in q[:, 3:7]."""
    norms = np.linalg.norm(q[:, 3:7], axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > 1e-6)
    if bad.size:
        raise EstimatorError(
            f"{where}: row {int(bad[0])} of 'q' has base quaternion q[3:7] of norm "
            f"{norms[bad[0]]:.6g}; it must be a unit quaternion x y z w"
        )


def jsonable(x):
    """Recursively turn numpy values into JSON types; NaN / inf become None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating | float):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


def write_json(path: str | Path, obj) -> None:
    """Write strict JSON (no NaN), creating the parent folder; atomically (``files``)."""
    p = check_output_path(path, make_parents=True)
    with atomic_write(p, "w") as fh:
        json.dump(jsonable(obj), fh, indent=1, allow_nan=False)
        fh.write("\n")


def run_cli(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Run ``main``; an ``EstimatorError`` prints ``error: ...`` and returns exit code 2;
    Ctrl-C says which outputs were written (the others are untouched) and returns 130."""
    try:
        return main(argv)
    except EstimatorError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        done = written_files()
        kept = f"written: {', '.join(done)}" if done else "no output written"
        print(f"interrupted: {kept}; any other output file is as it was", file=sys.stderr)
        return 130


def _shape_text(shape: tuple) -> str:
    inner = ", ".join("*" if s is None else str(s) for s in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"
