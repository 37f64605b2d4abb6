"""The one interface every tracking controller implements.

A controller is reset once per batch (with the trajectories it will fly, for
trackers that look ahead), then called once per control step with
the observed state ``(N, 12)`` and the reference sampled at that step; it returns
the radio setpoint ``(N, 4)`` (``[roll_deg, pitch_deg, yawrate_deg_s,
thrust_pwm]``, see :mod:`agiletrack.core.firmware`), ready for the simulator or for
cflib's ``send_setpoint``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.sim import SimConfig
from agiletrack.core.units import wrap_angle


@dataclass(frozen=True)
class Reference:
    """Flat-output reference at one control step (Eq. 3.12), batch-first.

    ``pos_m, vel_m_s, acc_m_s2, jerk_m_s3, snap_m_s4`` are ``(N, 3)``; ``yaw_rad``
    ``(N,)``.  ``turning`` ``(N,)`` bool marks the vehicles whose trajectory has a yaw
    spline, ``yaw_rate_rad_s`` ``(N,)`` their reference yaw rate (zero elsewhere); both
    ``None`` when no vehicle turns.  A constant-yaw vehicle is flown exactly as before
    yaw splines existed: :func:`yaw_rate_feedforward` and :func:`yaw_hold` leave its
    command untouched, bit for bit.

    ``active`` ``(N,)`` bool, or ``None`` (every vehicle): the vehicles whose commands
    still count.  A driver that reads nothing of a vehicle past its own span (a
    robustness sweep) marks it inactive; a tracker may then give it any finite setpoint
    at less cost (``cem`` skips its solve), and must fly the active ones exactly as it
    would otherwise (each vehicle's commands depend on its own rows only).
    """

    t_s: float
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    acc_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    snap_m_s4: np.ndarray
    yaw_rad: np.ndarray
    active: np.ndarray | None = None
    yaw_rate_rad_s: np.ndarray | None = None
    turning: np.ndarray | None = None

    @classmethod
    def from_samples(cls, t_s: float, samples, yaw_rad, active=None, yaw_rate_rad_s=None,
                     turning=None) -> Reference:
        """The reference of one step from ``samples (N, 5, 3)`` (pos, vel, acc, jerk,
        snap: what :meth:`~agiletrack.reference.trajectory.Trajectory.evaluate_all`
        gives, one row per vehicle) and ``yaw_rad (N,)``: the one place a closed loop
        (runner, avoid, fly) turns trajectory samples into a :class:`Reference`."""
        samples = np.asarray(samples)
        if samples.ndim != 3 or samples.shape[1:] != (5, 3):
            raise ValueError(f"Reference.from_samples: samples must be (N, 5, 3), "
                             f"got {samples.shape}")
        if (yaw_rate_rad_s is None) != (turning is None):
            raise ValueError("Reference.from_samples: yaw_rate_rad_s and turning go together")
        return cls(t_s=t_s, pos_m=samples[:, 0], vel_m_s=samples[:, 1],
                   acc_m_s2=samples[:, 2], jerk_m_s3=samples[:, 3], snap_m_s4=samples[:, 4],
                   yaw_rad=np.asarray(yaw_rad, dtype=float), active=active,
                   yaw_rate_rad_s=None if yaw_rate_rad_s is None else
                   np.asarray(yaw_rate_rad_s, dtype=float),
                   turning=None if turning is None else np.asarray(turning, dtype=bool))


def yaw_rate_feedforward(ref: Reference, r_rad_s):
    """A yaw-tracking controller's yaw-rate command ``r_rad_s`` ``(N,)`` plus the
    reference yaw rate, for the turning vehicles; the others' commands untouched."""
    if ref.turning is None:
        return r_rad_s
    return np.where(ref.turning, r_rad_s + ref.yaw_rate_rad_s, r_rad_s)


# decision: the yaw loop of the trackers that have none of their own (pid, cem, ppo) for a
# trajectory with a yaw spline: geometric's yaw gain (GeometricGains.yaw_kp_1_s), on the
# reference yaw rate fed forward; a constant-yaw trajectory keeps their yaw-rate command of 0
YAW_HOLD_KP_1_S = 2.0


def yaw_hold(ref: Reference, psi_rad: np.ndarray, r_rad_s=0.0):
    """The yaw-rate command [rad/s] of a tracker without a yaw loop: ``r_rad_s`` (its own,
    0) for the vehicles that do not turn, bit for bit; for the turning ones the reference
    yaw rate plus ``YAW_HOLD_KP_1_S`` times the wrapped yaw error."""
    if ref.turning is None:
        return r_rad_s
    cmd = ref.yaw_rate_rad_s + YAW_HOLD_KP_1_S * wrap_angle(ref.yaw_rad - psi_rad)
    return np.where(ref.turning, cmd, r_rad_s)


class Controller(abc.ABC):
    """Base class of trackers; subclasses set ``name`` and implement both methods.

    ``model_params`` is the vehicle a tracker *believes* in (nominal Crazyflie by
    default), never the simulated plant's ``SimConfig.params``: a robustness
    study varies the plant and keeps the trackers' models nominal.
    """

    name: str = ""
    model_params: CrazyflieParams = CRAZYFLIE

    @abc.abstractmethod
    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        """Prepare for ``n`` vehicles under ``config`` (clears all integrators);
        ``trajectories`` (length ``n``) is the whole reference, for look-ahead."""

    @abc.abstractmethod
    def __call__(self, state: np.ndarray, ref: Reference) -> np.ndarray:
        """Observed state ``(N, 12)`` and reference -> radio setpoint ``(N, 4)``."""
