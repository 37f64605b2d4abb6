"""Degree-5 clamped B-spline trajectories and everything around them (thesis §2.3,
docs/spec.md §3 and §7): the one import for the whole reference layer.

The pieces live in their own modules, and every name is re-exported here:

- :mod:`agiletrack.reference.spline`: :class:`Trajectory` (evaluation, time
  scaling, fitting, the file document), :class:`TrajectoryError`;
- :mod:`agiletrack.reference.files`: :func:`load_trajectory`, :func:`read_trajectory`
  and :func:`save_trajectory` (the B-spline JSON, waypoint CSV and uav_trajectories
  polynomial CSV);
- :mod:`agiletrack.reference.feasibility`: :func:`check_feasibility` (§2.3.2,
  Eq. 2.26-2.28) and :func:`scale_to_feasible`;
- :mod:`agiletrack.reference.suites`: the thesis Monte Carlo distribution
  (docs/spec.md §3, "thesis" suite), the wall-stop stress suite, the shapes outside
  the distribution and :func:`hover_trajectory`.

Conventions: SI units, NWU inertial frame (z up), times ``(T,)``, outputs
``(T, 3)``.
"""

from __future__ import annotations

from agiletrack.reference.feasibility import (
    SAMPLE_DT_S,
    Constraint,
    FeasibilityReport,
    Violation,
    check_feasibility,
    scale_to_feasible,
    scale_to_margin,
)
from agiletrack.reference.files import (
    POLY_ORIGIN_M,
    CsvFit,
    FileFormat,
    load_trajectory,
    read_trajectory,
    save_trajectory,
)
from agiletrack.reference.spline import (
    DEGREE,
    FIT_SECONDS_PER_CONTROL_POINT,
    FORMAT_TAG,
    Trajectory,
    TrajectoryError,
    interpolate_waypoints,
)
from agiletrack.reference.suites import (
    SHAPE_SLOWDOWN,
    SHAPES,
    THESIS_ALTITUDE_M,
    THESIS_N_WAYPOINTS,
    THESIS_NOMINAL_DURATION_S,
    THESIS_RATIO_RANGE,
    THESIS_WAYPOINT_SPAN_M,
    WALL_STOP_MARGIN_M,
    hover_trajectory,
    shape_trajectory,
    thesis_suite,
    thesis_trajectory,
    wall_stop_suite,
    wall_stop_variant,
)

__all__ = [
    "DEGREE",
    "FIT_SECONDS_PER_CONTROL_POINT",
    "FORMAT_TAG",
    "POLY_ORIGIN_M",
    "SAMPLE_DT_S",
    "SHAPES",
    "SHAPE_SLOWDOWN",
    "THESIS_ALTITUDE_M",
    "THESIS_NOMINAL_DURATION_S",
    "THESIS_N_WAYPOINTS",
    "THESIS_RATIO_RANGE",
    "THESIS_WAYPOINT_SPAN_M",
    "WALL_STOP_MARGIN_M",
    "Constraint",
    "CsvFit",
    "FeasibilityReport",
    "FileFormat",
    "Trajectory",
    "TrajectoryError",
    "Violation",
    "check_feasibility",
    "hover_trajectory",
    "interpolate_waypoints",
    "load_trajectory",
    "read_trajectory",
    "save_trajectory",
    "scale_to_feasible",
    "scale_to_margin",
    "shape_trajectory",
    "thesis_suite",
    "thesis_trajectory",
    "wall_stop_suite",
    "wall_stop_variant",
]
