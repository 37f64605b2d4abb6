"""The state layout every array of vehicle states uses: ``(N, 12)`` rows of
position [m], velocity [m/s] (world frame), ZYX Euler angles [rad] and body rates
[rad/s] (thesis Eq. 2.1), and the simulator's extended row ``(N, 16)`` with the four
actual motor PWMs after them.

Index with these names (``state[:, VX]``, ``state[:, POS]``), never with bare numbers.
"""

from __future__ import annotations

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
N_STATE = len(STATE_NAMES)

X, Y, Z, VX, VY, VZ, PHI, THETA, PSI, P, Q, R = range(N_STATE)

#: slices of the row: position, velocity, Euler angles, body rates (3 each)
POS = slice(X, Z + 1)
VEL = slice(VX, VZ + 1)
ATT = slice(PHI, PSI + 1)
RATES = slice(P, R + 1)
#: horizontal position and velocity; roll and pitch
POS_XY = slice(X, Y + 1)
VEL_XY = slice(VX, VY + 1)
TILT = slice(PHI, THETA + 1)

#: the simulator's extended row: the state, then the actual motor PWMs
N_MOTORS = 4
MOTOR_PWM = slice(N_STATE, N_STATE + N_MOTORS)
N_EXTENDED = N_STATE + N_MOTORS
