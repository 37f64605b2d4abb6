"""Reference trajectories: degree-5 clamped B-splines (:mod:`.spline`), their files
(:mod:`.files`), the feasibility check (:mod:`.feasibility`), and the suites the
experiments fly (:mod:`.suites`: thesis distribution, wall-stop, shapes, hover);
:mod:`.trajectory` re-exports all of them.

Imports only :mod:`agiletrack.core`."""
