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


@dataclass(frozen=True)
class Reference:
    """Flat-output reference at one control step (Eq. 3.12), batch-first.

    ``pos_m, vel_m_s, acc_m_s2, jerk_m_s3, snap_m_s4`` are ``(N, 3)``; ``yaw_rad``
    ``(N,)`` (constant per trajectory, so the reference yaw rate is zero).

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

    @classmethod
    def from_samples(cls, t_s: float, samples, yaw_rad, active=None) -> Reference:
        """The reference of one step from ``samples (N, 5, 3)`` (pos, vel, acc, jerk,
        snap: what :meth:`~agiletrack.reference.trajectory.Trajectory.evaluate_all`
        gives, one row per vehicle) and ``yaw_rad (N,)``: the one place a closed loop
        (runner, avoid, fly) turns trajectory samples into a :class:`Reference`."""
        samples = np.asarray(samples)
        if samples.ndim != 3 or samples.shape[1:] != (5, 3):
            raise ValueError(f"Reference.from_samples: samples must be (N, 5, 3), "
                             f"got {samples.shape}")
        return cls(t_s=t_s, pos_m=samples[:, 0], vel_m_s=samples[:, 1],
                   acc_m_s2=samples[:, 2], jerk_m_s3=samples[:, 3], snap_m_s4=samples[:, 4],
                   yaw_rad=np.asarray(yaw_rad, dtype=float), active=active)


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
