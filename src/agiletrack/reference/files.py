"""Trajectory files (docs/usage.md#trajectory-files): the JSON document
(``agiletrack.bspline/1``, docs/spec.md §7), waypoint CSV (``t,x,y,z`` [+ ``vx,vy,vz``,
``ax,ay,az``]: interpolated, or fitted by least squares) and the uav_trajectories /
Crazyswarm piecewise-polynomial CSV (``duration,x^0..x^7,y^0..,z^0..,yaw^0..yaw^7``)."""

from __future__ import annotations

import csv
import enum
import io
import json
import math
from pathlib import Path

import numpy as np

from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.errors import ConfigError
from agiletrack.reference.spline import (
    Trajectory,
    TrajectoryError,
    evaluate_pieces,
    fit_pieces,
    interpolate_waypoints,
    to_pieces,
)

_CSV_REQUIRED = ("t", "x", "y", "z")
_CSV_OPTIONAL = ("vx", "vy", "vz", "ax", "ay", "az", "yaw", "yawrate")

# decision: uav_trajectories files are relative to the take-off point (Crazyswarm flies
# them with relative=True from where the vehicle hovers); agiletrack puts that point in
# the middle of the thesis box, 1 m up, when it reads one and takes it off when it writes one
POLY_ORIGIN_M = (float((THESIS_BOX_M[0, 0] + THESIS_BOX_M[1, 0]) / 2),
                 float((THESIS_BOX_M[0, 1] + THESIS_BOX_M[1, 1]) / 2), 1.0)
# the firmware's pieces are degree 7: PP_DEGREE, PP_SIZE in src/modules/interface/pptraj.h:43-44
# of crazyflie-firmware tag 2026.08
POLY_MAX_COEFFS = 8
# pieces must join within these (the published files round coefficients to 1e-6)
POLY_JOIN_TOL_M = 1e-3
POLY_JOIN_TOL_M_S = 1e-2
POLY_JOIN_TOL_RAD = 1e-3  # a turning yaw's pieces join within these (decision: the same
POLY_JOIN_TOL_RAD_S = 1e-2  # numbers as position's and velocity's)
POLY_YAW_TOL_RAD = 1e-6  # a yaw whose coefficients move less than this is one constant
WAYPOINTS_DT_S = 0.1  # waypoint CSV written: a row every this many seconds, and the end


class FileFormat(enum.Enum):
    """Trajectory file formats."""

    BSPLINE = "bspline"  # agiletrack.bspline/1 JSON
    WAYPOINTS = "waypoints"  # t,x,y,z[,vx,vy,vz][,ax,ay,az][,yaw[,yawrate]] CSV
    POLY = "poly"  # uav_trajectories piecewise polynomials, CSV


class CsvFit(enum.Enum):
    """How a waypoint CSV becomes a trajectory."""

    INTERPOLATE = "interpolate"  # through every waypoint (minimum snap)
    LSQ = "lsq"  # least squares with uniform knots (misses the waypoints)


def load_trajectory(path, *, fit: CsvFit | str = CsvFit.INTERPOLATE, n_control_points=None,
                    offset_m=None) -> Trajectory:
    """Read a trajectory file, its format told by its extension and, for ``.csv``, its
    header (``duration,...``: polynomial pieces; ``t,x,y,z...``: waypoints).

    ``fit``: waypoints are interpolated (default) or fitted by least squares
    (``n_control_points`` then, default about one per 0.25 s).  ``offset_m`` (3,) is
    added to every position (default none); a polynomial file's positions, relative to
    the take-off point, are also moved by :data:`POLY_ORIGIN_M`."""
    return read_trajectory(path, fit=fit, n_control_points=n_control_points,
                           offset_m=offset_m)[0]


def read_trajectory(path, *, fit: CsvFit | str = CsvFit.INTERPOLATE, n_control_points=None,
                    offset_m=None) -> tuple[Trajectory, dict]:
    """:func:`load_trajectory` and what the reading did: ``{"format": ...,
    "rows": ..., "max_deviation_m": ...}`` (how far the trajectory passes from the
    file's waypoints or polynomials; 0 where exact to rounding)."""
    from agiletrack.core.checks import parse_enum
    fit = parse_enum(CsvFit, fit, "fit")
    offset = _offset(offset_m)
    src = str(path)
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in (".json", ".csv"):
        raise TrajectoryError(src, "file", f"unsupported extension {p.suffix!r} "
                              "(expected .json or .csv)")
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise TrajectoryError(src, "file", "no such file") from None
    except IsADirectoryError:
        raise TrajectoryError(src, "file", "is a directory") from None
    except PermissionError:
        raise TrajectoryError(src, "file", "permission denied") from None
    except OSError as exc:
        raise TrajectoryError(src, "file", f"cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise TrajectoryError(src, "file", "not UTF-8 text") from None
    if ext == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise TrajectoryError(src, "json", f"invalid JSON at line {exc.lineno} column "
                                  f"{exc.colno}: {exc.msg}") from None
        except RecursionError:
            raise TrajectoryError(src, "json", "nested too deeply") from None
        traj = Trajectory.from_dict(doc, source=src)
        return _moved(traj, offset), {"format": FileFormat.BSPLINE.value, "rows": None,
                                      "max_deviation_m": 0.0}
    rows = _rows(text)
    if rows and rows[0] and rows[0][0].lstrip("#").strip().lower() == "duration":
        return _load_poly(rows, src, offset + np.array(POLY_ORIGIN_M))
    return _load_csv(rows, src, fit, n_control_points, offset)


def _offset(offset_m) -> np.ndarray:
    if offset_m is None:
        return np.zeros(3)
    off = np.asarray(offset_m, dtype=float)
    if off.shape != (3,) or not np.all(np.isfinite(off)):
        raise ConfigError(f"offset: must be three finite numbers [m], got {offset_m!r}")
    return off


def _moved(traj: Trajectory, offset: np.ndarray) -> Trajectory:
    if not np.any(offset):
        return traj
    return Trajectory(traj.knots_s, traj.control_points_m + offset, yaw_rad=traj.yaw_rad,
                      yaw_control_points_rad=traj.yaw_control_points_rad,
                      source=traj.source)  # a clamped spline moves with its control points


def _rows(text: str) -> list[list[str]]:
    """The non-blank CSV rows; where the header ends in a comma (published polynomial
    files do, and their rows with it), without the empty cell it leaves on each row."""
    rows = [row for row in csv.reader(io.StringIO(text)) if any(c.strip() for c in row)]
    if rows and len(rows[0]) > 1 and not rows[0][-1].strip():
        rows = [row[:-1] if row and not row[-1].strip() else row for row in rows]
    return rows


def _load_csv(rows: list, src: str, fit: CsvFit, n_control_points,
              offset: np.ndarray) -> tuple[Trajectory, dict]:
    if not rows:
        raise TrajectoryError(src, "header", "file is empty")
    header = [c.strip().lower() for c in rows[0]]
    for name in header:
        if name not in _CSV_REQUIRED + _CSV_OPTIONAL:
            raise TrajectoryError(src, "header", f"unknown column {name!r} (allowed: "
                                  f"{','.join(_CSV_REQUIRED + _CSV_OPTIONAL)})")
        if header.count(name) > 1:
            raise TrajectoryError(src, "header", f"duplicate column {name!r}")
    for name in _CSV_REQUIRED:
        if name not in header:
            raise TrajectoryError(src, "header", f"missing column {name!r} "
                                  "(need t,x,y,z)")
    data = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:]):
        line = r + 2
        if len(row) != len(header):
            raise TrajectoryError(src, f"row {line}", f"has {len(row)} values, "
                                  f"expected {len(header)}")
        for j, cell in enumerate(row):
            if not cell.strip() and header[j] in _CSV_OPTIONAL:
                data[r, j] = np.nan  # a blank velocity or acceleration: free there
                continue
            try:
                v = float(cell)
            except ValueError:
                raise TrajectoryError(src, header[j], f"row {line}: not a number: "
                                      f"{cell.strip()!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(src, header[j], f"row {line}: NaN or infinite value "
                                      "(leave a velocity or acceleration blank to free it)")
            data[r, j] = v
    col = {name: j for j, name in enumerate(header)}
    t = data[:, col["t"]]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise TrajectoryError(src, "t", f"row {bad[0] + 3}: times must be strictly increasing")
    pos = data[:, [col["x"], col["y"], col["z"]]] + offset
    groups = {}
    yaw = rate = None
    if "yawrate" in col and "yaw" not in col:
        raise TrajectoryError(src, "yawrate", "needs a yaw column")
    if "yawrate" in col:
        rate = data[:, col["yawrate"]]  # blank: free there
    if "yaw" in col:
        yaw = data[:, col["yaw"]]
        if np.isnan(yaw).any():
            raise TrajectoryError(src, "yaw", f"row {int(np.flatnonzero(np.isnan(yaw))[0]) + 2}: "
                                  "blank; a yaw column gives the yaw at every waypoint")
        big = np.flatnonzero(np.abs(yaw) > 2 * math.pi)
        if big.size:  # degrees, most likely: unwrapped they would turn some other way
            raise TrajectoryError(src, "yaw", f"row {int(big[0]) + 2}: {yaw[big[0]]:g} is more "
                                  "than 2 pi; the yaw column is in radians (a turn of several "
                                  "revolutions is given wrapped: it is unwrapped)")
        if fit is CsvFit.LSQ:
            raise TrajectoryError(src, "yaw", "a least-squares fit takes positions only "
                                  "(interpolate to follow a yaw)")
    for names in (("vx", "vy", "vz"), ("ax", "ay", "az")):
        present = [n for n in names if n in col]
        if present and fit is CsvFit.LSQ:
            raise TrajectoryError(src, present[0], "a least-squares fit takes positions only "
                                  "(interpolate to honour velocities and accelerations)")
        if present:
            block = np.full((t.size, 3), np.nan)
            for j, n in enumerate(names):
                if n in col:
                    block[:, j] = data[:, col[n]]
            groups[names[0][0]] = block
    info = {"format": FileFormat.WAYPOINTS.value, "rows": int(t.size), "waypoints_m": pos}
    if fit is CsvFit.LSQ:
        traj = Trajectory.fit_samples(t, pos, n_control_points, source=src)
        miss = np.linalg.norm(traj.evaluate(t) - pos, axis=1)
        worst = int(np.argmax(miss))
        info.update(max_deviation_m=float(miss[worst]), worst_row=worst + 2,
                    worst_t_s=float(t[worst]))
        return traj, info
    if n_control_points is not None:
        raise ConfigError("n_control_points: only for a least-squares fit (fit='lsq')")
    traj = interpolate_waypoints(t, pos, groups.get("v"), groups.get("a"), yaw_rad=yaw,
                                 yaw_rate_rad_s=rate, source=src)
    info["max_deviation_m"] = float(np.linalg.norm(traj.evaluate(t) - pos, axis=1).max())
    return traj, info


# ------------------------------------------------------------ polynomial pieces
def _poly_header(n_coeffs: int) -> list[str]:
    return ["duration"] + [f"{a}^{k}" for a in ("x", "y", "z", "yaw") for k in range(n_coeffs)]


def _join_gap(breaks: np.ndarray, coeffs: np.ndarray, p: int, order: int) -> np.ndarray:
    """``(A,)``: derivative ``order`` at the end of piece ``p`` minus at the start of
    piece ``p + 1`` (``coeffs`` ``(P, A, K)``)."""
    at = breaks[p + 1: p + 2]
    end = evaluate_pieces(breaks[p:p + 2], coeffs[p:p + 1], at, order)[0]
    start = evaluate_pieces(breaks[p + 1:p + 3], coeffs[p + 1:p + 2], at, order)[0]
    return end - start


def _check_joins(src: str, breaks: np.ndarray, coeffs: np.ndarray, checks) -> None:
    """Every piece joins the one before: ``checks`` ``((order, tol, what, unit), ...)``;
    the first gap past its ``tol`` is refused naming the row."""
    for p in range(coeffs.shape[0] - 1):
        for order, tol, what, unit in checks:
            gap = float(np.abs(_join_gap(breaks, coeffs, p, order)).max())
            if gap > tol:
                raise TrajectoryError(src, f"row {p + 3}", f"does not join the piece before: "
                                      f"{what} jumps by {gap:.4g} {unit} (more than {tol:g})")


def _load_poly(rows: list, src: str, offset: np.ndarray) -> tuple[Trajectory, dict]:
    header = [c.strip().lower() for c in rows[0]]
    header[0] = header[0].lstrip("#").strip()
    n_coeffs = (len(header) - 1) // 4
    if not 1 <= n_coeffs <= POLY_MAX_COEFFS or header != _poly_header(n_coeffs):
        raise TrajectoryError(src, "header", "expected duration,x^0..x^K,y^0..y^K,z^0..z^K,"
                              f"yaw^0..yaw^K with K < {POLY_MAX_COEFFS} (uav_trajectories)")
    if len(rows) < 2:
        raise TrajectoryError(src, "row 2", "no polynomial piece")
    data = np.empty((len(rows) - 1, len(header)))
    for r, row in enumerate(rows[1:]):
        line = r + 2
        if len(row) != len(header):
            raise TrajectoryError(src, f"row {line}", f"has {len(row)} values, expected "
                                  f"{len(header)} (duration and {n_coeffs} coefficients for "
                                  "each of x, y, z, yaw)")
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                raise TrajectoryError(src, f"row {line}", f"{header[j]}: not a number: "
                                      f"{cell.strip()!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(src, f"row {line}", f"{header[j]}: NaN or infinite")
            data[r, j] = v
    dur = data[:, 0]
    for r in np.flatnonzero(dur <= 0):
        raise TrajectoryError(src, f"row {r + 2}", f"duration must be > 0 s, got {dur[r]:g}")
    coeffs = data[:, 1:].reshape(-1, 4, n_coeffs)  # (P, x/y/z/yaw, K)
    xyz, yaw = coeffs[:, :3, :], coeffs[:, 3, :]
    breaks = np.concatenate(([0.0], np.cumsum(dur)))
    _check_joins(src, breaks, xyz, ((0, POLY_JOIN_TOL_M, "position", "m"),
                                    (1, POLY_JOIN_TOL_M_S, "velocity", "m/s")))
    turning = ((np.abs(yaw[:, 1:]).max(axis=1, initial=0.0) > POLY_YAW_TOL_RAD)
               | (np.abs(yaw[:, 0] - yaw[0, 0]) > POLY_YAW_TOL_RAD))
    if turning.any():  # a yaw that turns: its joins
        yaw3 = yaw[:, None, :]  # (P, 1, K), a view: the shifts below show in it
        for p in range(len(dur) - 1):
            # a piece that starts a whole turn away continues the yaw (a file that wraps it)
            turns = round(float(_join_gap(breaks, yaw3, p, 0)[0]) / (2 * math.pi))
            if turns:
                yaw[p + 1:, 0] += 2 * math.pi * turns
        _check_joins(src, breaks, yaw3, ((0, POLY_JOIN_TOL_RAD, "yaw", "rad"),
                                         (1, POLY_JOIN_TOL_RAD_S, "yaw rate", "rad/s")))
    shifted = xyz.copy()
    shifted[:, :, 0] += offset
    if turning.any():  # the yaw a fourth axis of the fit: a yaw spline
        shifted = np.concatenate([shifted, yaw[:, None, :]], axis=1)
    traj, worst = fit_pieces(breaks, shifted, yaw_rad=float(yaw[0, 0]), source=src)
    return traj, {"format": FileFormat.POLY.value, "rows": len(dur),
                  "max_deviation_m": worst}


# ------------------------------------------------------------------- writing
def trajectory_file_format(path, fmt: FileFormat | str | None = None) -> FileFormat:
    """The format to write ``path`` in: ``fmt``, else by extension (``.json``: the
    B-spline document, ``.csv``: polynomial pieces)."""
    from agiletrack.core.checks import parse_enum
    if fmt is not None:
        return parse_enum(FileFormat, fmt, "format")
    ext = Path(path).suffix.lower()
    if ext == ".json":
        return FileFormat.BSPLINE
    if ext == ".csv":
        return FileFormat.POLY
    raise ConfigError(f"{path}: unsupported extension {Path(path).suffix!r} (expected .json "
                      "or .csv)")


def trajectory_text(traj: Trajectory, fmt: FileFormat | str, *,
                    dt_s: float = WAYPOINTS_DT_S) -> str:
    """The file text of ``traj`` in ``fmt``: the JSON document; polynomial pieces (one
    row per knot span, exact, relative to :data:`POLY_ORIGIN_M`); or waypoints every
    ``dt_s`` with velocity and acceleration (interpolating them gives the curve back
    within micrometres)."""
    from agiletrack.core.checks import parse_enum
    fmt = parse_enum(FileFormat, fmt, "format")
    if fmt is FileFormat.BSPLINE:
        return json.dumps(traj.to_dict(), allow_nan=False) + "\n"
    if fmt is FileFormat.POLY:
        dur, coeffs = to_pieces(traj)
        coeffs = coeffs.copy()
        coeffs[:, :3, 0] -= np.array(POLY_ORIGIN_M)
        n = POLY_MAX_COEFFS
        lines = [",".join(_poly_header(n))]
        for d, c in zip(dur, coeffs, strict=True):
            cells = [d]
            for axis in range(c.shape[0]):  # x, y, z, and a yaw spline's own pieces
                cells += list(c[axis]) + [0.0] * (n - c.shape[1])
            if not traj.turns:
                cells += [traj.yaw_rad] + [0.0] * (n - 1)
            lines.append(",".join(repr(float(v)) for v in cells))
        return "\n".join(lines) + "\n"
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ConfigError(f"dt: must be > 0 s, got {dt_s!r}")
    n = max(1, math.ceil(traj.duration_s / dt_s - 1e-9))
    t = np.append(traj.t_start_s + dt_s * np.arange(n), traj.t_end_s)
    t = t[np.concatenate((np.diff(t) > 1e-9, [True]))]
    ref = traj.reference(t)
    columns = _CSV_REQUIRED + _CSV_OPTIONAL
    # the yaw and its rate for a yaw spline; a constant yaw other than 0 as a yaw column
    if traj.turns:
        yaw = np.column_stack([traj.yaw(t), traj.yaw(t, 1)])
    elif traj.yaw_rad != 0.0:
        yaw, columns = traj.yaw(t)[:, None], columns[:-1]
    else:
        yaw, columns = None, columns[:-2]
    lines = [",".join(columns)]
    for k in range(t.size):
        vals = (t[k], *ref["pos_m"][k], *ref["vel_m_s"][k], *ref["acc_m_s2"][k],
                *(() if yaw is None else yaw[k]))
        lines.append(",".join(repr(float(v)) for v in vals))
    return "\n".join(lines) + "\n"


def save_trajectory(traj: Trajectory, path, fmt: FileFormat | str | None = None, *,
                    dt_s: float = WAYPOINTS_DT_S) -> FileFormat:
    """Write ``traj`` to ``path`` atomically in ``fmt`` (default by extension:
    :func:`trajectory_file_format`); returns the format written."""
    from agiletrack.core._io import write_text
    fmt = trajectory_file_format(path, fmt)
    write_text(path, trajectory_text(traj, fmt, dt_s=dt_s))
    return fmt
