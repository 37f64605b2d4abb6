"""The flight arena: the thesis's environment bounds (§4.2), the one box that the
closed-loop runner, the learning environments, the ``ppo`` observation, the wall
shield, the swarm planner and the trajectory suites all refer to."""

from __future__ import annotations

import numpy as np

#: ``(2, 3)`` [min, max] corners [m] of the thesis environment: 0 < x < 4, 0 < y < 4,
#: 0 < z < 2 m (thesis §4.2), read-only
THESIS_BOX_M = np.array([[0.0, 0.0, 0.0], [4.0, 4.0, 2.0]])
THESIS_BOX_M.setflags(write=False)
