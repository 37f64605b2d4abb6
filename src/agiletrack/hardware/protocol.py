"""The wire formats shared by the virtual Crazyflie (:mod:`~agiletrack.hardware.sitl`)
and the flight code (:mod:`~agiletrack.hardware.fly`): the sitl's addresses, its pose
stream (datagram layout, status flags) and the quaternion / Euler conversions both
sides use.

Pose datagram (little-endian, ``POSE_STRUCT``): magic ``b"AGP1"``, vehicle (uint16),
flags (uint16, :class:`PoseFlag` bits), sequence number (uint32), sim time [s] (float64),
position [m] (3 x float64), attitude quaternion w, x, y, z (4 x float64).  A client
subscribes by sending ``POSE_SUBSCRIBE`` to the pose port (the vehicle's CRTP port +
``POSE_PORT_OFFSET``) and leaves with ``POSE_UNSUBSCRIBE``.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 19850  # cflib's UDP driver scans 19850..19859
POSE_PORT_OFFSET = 1000
POSE_MAGIC = b"AGP1"
POSE_SUBSCRIBE = b"AGPS"
POSE_UNSUBSCRIBE = b"AGPU"
# decision: a subscription lapses this long after its last POSE_SUBSCRIBE, so a client that
# went away stops costing datagrams; a client renews every POSE_RENEW_S
POSE_SUBSCRIPTION_S = 5.0
POSE_RENEW_S = 1.0
POSE_STRUCT = struct.Struct("<4sHHId3d4d")


class PoseFlag(enum.IntFlag):
    """The pose datagram's status bits.  The values are the wire format: never renumber."""

    NONE = 0
    MOTORS_ON = 1  # the setpoint in force has thrust
    WDT_LEVEL = 2  # setpoint watchdog: no setpoint for 0.5 s, levelled off
    WDT_SHUTDOWN = 4  # setpoint watchdog: no setpoint for 2 s, motors off
    THRUST_LOCKED = 8  # thrust lock closed (no zero-thrust setpoint since)
    CRASHED = 16  # the vehicle is no longer flying (the simulator's exit status)


def euler_to_quat(phi, theta, psi) -> np.ndarray:
    """ZYX Euler angles [rad] ``(N,)`` -> quaternion ``(N, 4)`` [w, x, y, z] (body -> world)."""
    cr, sr = np.cos(np.asarray(phi) / 2), np.sin(np.asarray(phi) / 2)
    cp, sp = np.cos(np.asarray(theta) / 2), np.sin(np.asarray(theta) / 2)
    cy, sy = np.cos(np.asarray(psi) / 2), np.sin(np.asarray(psi) / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=-1)


def quat_to_euler(q) -> np.ndarray:
    """Quaternion ``(..., 4)`` [w, x, y, z] -> ZYX Euler angles ``(..., 3)`` [rad]."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=-1)


@dataclass(frozen=True)
class Pose:
    """One pose-stream datagram, decoded."""

    vehicle: int
    flags: PoseFlag
    seq: int
    t_s: float
    pos_m: np.ndarray
    quat_wxyz: np.ndarray


def pack_pose(vehicle: int, flags: int, seq: int, t_s: float, pos_m, quat_wxyz) -> bytes:
    return POSE_STRUCT.pack(POSE_MAGIC, vehicle, flags, seq & 0xFFFFFFFF, t_s,
                            *(float(v) for v in pos_m), *(float(v) for v in quat_wxyz))


def unpack_pose(data: bytes) -> Pose | None:
    """Decode a pose datagram; ``None`` for anything else."""
    if len(data) != POSE_STRUCT.size or not data.startswith(POSE_MAGIC):
        return None
    v = POSE_STRUCT.unpack(data)
    return Pose(vehicle=v[1], flags=PoseFlag(v[2]), seq=v[3], t_s=v[4], pos_m=np.array(v[5:8]),
                quat_wxyz=np.array(v[8:12]))
