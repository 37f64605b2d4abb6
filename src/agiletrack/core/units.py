"""The model's conversions, each written once: motor PWM <-> RPM (thesis Eq. 2.11),
RPM <-> collective thrust (``4 C_T RPM^2``, Table 2.1) and the angle wrap.

The scalar kernels (``@leaf``) are what compiled code calls; the numpy functions
call the same kernels over arrays, so a compiled loop and a numpy caller get the
same bits by construction.

:func:`wrap_angle` is numpy only: its ``np.angle`` form (``arctan2``, which numpy
evaluates with its own vectorised code) differs from the C library's ``atan2`` that
a compiled kernel calls in the last bit on about one input in ten (measured), and
today's figures use the numpy form.  It has no compiled caller.
"""

from __future__ import annotations

import math

import numpy as np

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core._jit import leaf


@leaf
def rpm_of_pwm(pwm, rpm_per_pwm, rpm_offset, motor_off_pwm):
    """Eq. 2.11 ``RPM = rpm_per_pwm PWM + rpm_offset`` of one motor at actual PWM
    ``pwm``; a motor below ``motor_off_pwm`` is stopped (0 RPM)."""
    if pwm < motor_off_pwm:
        return 0.0
    return rpm_per_pwm * pwm + rpm_offset


@leaf
def pwm_of_rpm(rpm, rpm_per_pwm, rpm_offset):
    """Eq. 2.11 inverted: the PWM at which a motor turns at ``rpm``."""
    return (rpm - rpm_offset) / rpm_per_pwm


@leaf
def thrust_of_rpm(rpm, ct4):
    """Collective thrust [N] of four motors at ``rpm`` each, ``ct4 = 4 C_T``."""
    return ct4 * rpm * rpm


@leaf
def rpm_of_thrust(thrust_n, ct4):
    """RPM per motor at which four motors give ``thrust_n`` >= 0 (``ct4 = 4 C_T``)."""
    return math.sqrt(thrust_n / ct4)


@leaf
def _rpm_of_pwm_all(pwm, rpm_per_pwm, rpm_offset, motor_off_pwm, out):
    for i in range(pwm.shape[0]):
        out[i] = rpm_of_pwm(pwm[i], rpm_per_pwm, rpm_offset, motor_off_pwm)


def motor_rpm(pwm, rpm_per_pwm: float, rpm_offset: float, motor_off_pwm: float):
    """:func:`rpm_of_pwm` of every entry of ``pwm`` (any shape)."""
    x = np.ascontiguousarray(pwm, dtype=float)
    out = np.empty_like(x)
    _rpm_of_pwm_all(x.reshape(-1), float(rpm_per_pwm), float(rpm_offset), float(motor_off_pwm),
                    out.reshape(-1))
    return out


def wrap_angle(angle_rad):
    """``angle_rad`` wrapped to ``(-pi, pi]`` (numpy; see the module doc)."""
    return np.angle(np.exp(1j * np.asarray(angle_rad)))
