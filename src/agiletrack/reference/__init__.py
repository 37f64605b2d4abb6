"""Reference trajectories: degree-5 clamped B-splines, their files, the feasibility
check, and the suites the experiments fly (thesis distribution, wall-stop, shapes).

Imports only :mod:`agiletrack.core`."""
