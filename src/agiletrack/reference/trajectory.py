"""Degree-5 clamped B-spline trajectories and everything around them (thesis §2.3,
docs/spec.md §3 and §7): the one import for the whole reference layer.

The pieces live in their own modules, and every name is re-exported here:

- :mod:`agiletrack.reference.spline`: :class:`Trajectory` (evaluation, time
  scaling, fitting, the file document), :class:`TrajectoryError`;
- :mod:`agiletrack.reference.files`: :func:`load_trajectory` (JSON and CSV files);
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
)
from agiletrack.reference.files import load_trajectory
from agiletrack.reference.spline import (
    DEGREE,
    FIT_SECONDS_PER_CONTROL_POINT,
    FORMAT_TAG,
    Trajectory,
    TrajectoryError,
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
    "FeasibilityReport",
    "Trajectory",
    "TrajectoryError",
    "Violation",
    "check_feasibility",
    "hover_trajectory",
    "load_trajectory",
    "scale_to_feasible",
    "shape_trajectory",
    "thesis_suite",
    "thesis_trajectory",
    "wall_stop_suite",
    "wall_stop_variant",
]
