"""Trajectory files: the JSON document (docs/spec.md §7) and CSV samples, fitted."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from agiletrack.reference.spline import Trajectory, TrajectoryError

_CSV_REQUIRED = ("t", "x", "y", "z")
_CSV_OPTIONAL = ("vx", "vy", "vz", "ax", "ay", "az")


def load_trajectory(path) -> Trajectory:
    """Read a ``*.json`` file (docs/spec.md §7) or fit a ``*.csv`` of samples
    (header ``t,x,y,z`` [+ ``vx,vy,vz,ax,ay,az``], positions are fitted)."""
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
        return Trajectory.from_dict(doc, source=src)
    return _load_csv(text, src)


def _load_csv(text: str, src: str) -> Trajectory:
    rows = [row for row in csv.reader(io.StringIO(text)) if any(c.strip() for c in row)]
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
            try:
                v = float(cell)
            except ValueError:
                raise TrajectoryError(src, header[j], f"row {line}: not a number: "
                                      f"{cell.strip()!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(src, header[j], f"row {line}: NaN or infinite value")
            data[r, j] = v
    col = {name: j for j, name in enumerate(header)}
    t = data[:, col["t"]]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise TrajectoryError(src, "t", f"row {bad[0] + 3}: times must be strictly increasing")
    pos = data[:, [col["x"], col["y"], col["z"]]]
    return Trajectory.fit_samples(t, pos, source=src)
