"""A virtual Crazyflie: the simulator behind cflib's UDP link, in real time.

cflib (PyPI ``cflib``) connects to ``udp://HOST:PORT`` with its UDP driver:
each datagram is exactly one CRTP packet, byte 0 the header
(``port << 4 | 0b1100 | channel``), then up to 30 payload bytes.  This module
answers that link as a Crazyflie would, far enough for ``SyncCrazyflie`` to
connect and for ``commander.send_setpoint`` to fly:

* link control (port 15): echo (channel 0, cflib's latency ping), the
  "Bitcraze Crazyflie" source string (channel 1), null packets (``0xFF``, what
  cflib's UDP scan probes with);
* platform (port 13): the CRTP protocol version (:data:`PROTOCOL_VERSION`, so
  cflib uses the version-2 table-of-contents commands);
* log (port 5): reset, an empty table of contents; block requests are refused
  (``ENOENT``): the pose reaches the off-board loop through the pose stream
  below, not through log blocks;
* parameters (port 2): a small table of contents (:data:`PARAMS`) with values,
  so cflib's "all parameters updated" (``SyncCrazyflie.wait_for_params``) fires;
* memory (port 4): no memories;
* commander (port 3, channel 0): the legacy roll/pitch/yaw-rate/thrust setpoint
  exactly as ``send_setpoint`` packs it, ``<fffH``, with the pitch negated on
  the wire; commander-generic (port 7) ``STOP`` and notify-setpoint-stop.

The table-of-contents CRC is the CRC-32 of the entries' bytes, so cflib's TOC
cache (keyed by that CRC) can never serve a stale table.

Firmware behaviour emulated: the commander of the firmware preset the vehicles
run (``SimConfig.firmware``, :mod:`agiletrack.core.presets`; :class:`Commander`).
Its times and thrust limits are the preset's fields (``level_off_after_s``,
``shutdown_after_s``, ``thrust_off_max_raw``, ``thrust_max_raw``,
``lock_until_reboot``).

* ``thesis`` (the default; the thesis model has no commander of its own, so the
  sitl puts the current firmware's legacy commander in front of it, without the
  supervisor; bitcraze/crazyflie-firmware ``src/modules/src/commander.c``,
  ``src/modules/interface/commander.h``, ``src/modules/src/crtp_commander_rpyt.c``):

  - thrust lock: thrust is forced to 0 until a setpoint with thrust 0 arrives
    (unlock), and the lock closes again when the commander's priority dropped to
    "disabled" (after the level-off timeout below);
  - thrust below 1000 is 0, thrust above 60000 is 60000 (``MIN_THRUST``,
    ``MAX_THRUST``: the ``current`` preset's ``thrust_off_max_raw`` + 1 and
    ``thrust_max_raw``);
  - setpoint watchdog: more than 500 ms without a setpoint
    (``COMMANDER_WDT_TIMEOUT_STABILIZE``) levels off: roll, pitch and yaw rate
    0, thrust kept; more than 2000 ms (``COMMANDER_WDT_TIMEOUT_SHUTDOWN``) gives
    the null setpoint: motors off;
  - ``STOP`` (commander-generic type 0) stops the motors at once;
    notify-setpoint-stop moves the last setpoint's time stamp back so that the
    shutdown timeout falls ``remain_valid_ms`` later.

* ``legacy-2015`` (tag 2015.08.1, ``modules/src/commander.c``):

  - thrust locked at start (commander.c:76) until a setpoint with thrust 0
    (commander.c:91-93);
  - thrust <= 1000 is 0, above 60000 is 60000 (commander.c:34-35, 192-204);
  - more than 500 ms without a setpoint: roll, pitch and yaw 0, thrust kept
    (commander.h:38, commander.c:105-110); more than 2000 ms: thrust 0 and the
    thrust lock closed again, a zero-thrust setpoint opens it (commander.c:111-117);
  - no commander-generic port (``modules/interface/crtp.h:40-46``): ``STOP`` and
    notify-setpoint-stop packets are dropped.

* ``current`` (tag 2026.08, ``src/modules/src/crtp_commander_rpyt.c``,
  ``commander.c``, ``crtp_commander.c``, ``supervisor.c``,
  ``supervisor_state_machine.c``):

  - thrust locked at start until a packet with thrust 0
    (crtp_commander_rpyt.c:77, 125-130; the priority is "disabled" only from
    boot to the first setpoint, commander.c:65, so it never re-locks);
  - thrust below 1000 is 0, above 60000 is 60000 (crtp_commander_rpyt.c:135-139);
  - more than 500 ms without a setpoint: level off, roll and pitch 0, yaw rate 0,
    thrust kept (supervisor.c:58, 482-484, 625-635);
  - more than 2000 ms: motors stopped (supervisor.c:59, 485-487, 637-639) and, if
    the vehicle was flying when the level-off began (motors on within
    :data:`IS_FLYING_HYSTERESIS_S`, supervisor.c:55-56, 278-301; the state
    machine goes Flying -> WarningLevelOut -> ExceptFreeFall -> Locked,
    supervisor_state_machine.c:195-234, 286-324), LOCKED UNTIL RESTART
    (supervisor.c:434-435, "Locked, reboot required"): no packet unlocks it, the
    pose stream reports ``WDT_SHUTDOWN | THRUST_LOCKED`` and the event log says so;
    only a new sitl process clears it;
  - ``STOP`` gives the zero setpoint and refreshes the watchdog
    (crtp_commander_generic.c:85-91, crtp_commander.c:118-123);
    notify-setpoint-stop only relaxes the priority (crtp_commander.c:97-103):
    ``remain_valid_ms`` is ignored.

  "Motors on" is the setpoint in force having thrust (the ``MOTORS_ON`` flag);
  the firmware's own test is a motor PWM above idle.

Non-finite setpoints: the firmware (2026.08) has no check; crtp_commander_rpyt.c copies
the floats into the setpoint, controller_pid.c feeds them to the attitude PIDs, pid.c
clamps a NaN integral (``constrain`` is ``fminf(max, fmaxf(min, v))``, num.c:103-106)
but passes a NaN proportional term on, attitude_pid_controller.c:46-55 converts it to
``int16_t`` (undefined behaviour in C), and a NaN yaw rate keeps the yaw setpoint NaN
until a zero-thrust setpoint (controller_pid.c:88, 163-179).  Decision: the sitl refuses
such a packet, keeps the setpoint in force (the watchdog's clock not refreshed) and logs
that the firmware would have flown it; the simulation never sees a NaN.  Link hardening
(one controlling client, capped and lapsing pose subscriptions, bounded logs):
docs/hardware.md#the-virtual-crazyflie.

Every control period (``SimConfig.control_hz``, 100 Hz) is one
:meth:`Simulator.step` under the setpoint in force, on a wall-clock schedule.

Plant (``SimConfig.plant``, :mod:`agiletrack.core.plant`; drawn per vehicle from
``seed``): everything the plant model changes in the simulator applies, on top
of the UDP link's own delay (its setpoint latency, jitter and loss, motors,
battery, mass, wind, ground effect).  Its sensing reaches the pose stream: the
streamed position and attitude are the simulator's observation (position noise,
attitude noise and drifting bias; a lost mocap frame repeats the last position).
Gyro noise and the velocity estimate do not: the stream carries no rates or
velocity (``fly`` differentiates the positions itself).  With the nominal plant
the stream is the true pose, as before.

Pose stream (the virtual motion capture): vehicle ``i`` listens on UDP
``port_i + POSE_PORT_OFFSET`` (``port_i = port + i``).  A client sends
:data:`POSE_SUBSCRIBE` there; from then on every control period it receives one
datagram :data:`POSE_STRUCT` (little-endian, 76 bytes)::

    magic     4s   b"AGP1"
    vehicle   u16  index i
    flags     u16  PoseFlag bits (motors on, watchdog level-off / shutdown,
                   thrust locked, crashed)
    seq       u32  period counter
    t_s       f64  simulated time of this pose [s]
    x, y, z   3 f64  position [m], NWU
    qw..qz    4 f64  attitude quaternion body -> world (ZYX Euler of Eq. 2.2)

:data:`POSE_UNSUBSCRIBE` ends a subscription.  The vehicles start on the
ground, at rest, motors stopped.
"""

from __future__ import annotations

import collections
import contextlib
import errno
import math
import select
import socket
import struct
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from agiletrack.core.errors import ConfigError
from agiletrack.core.plant import plant_record
from agiletrack.core.presets import CURRENT, THESIS, FirmwareName, FirmwarePreset, firmware_preset
from agiletrack.core.sim import ExitStatus, SimConfig, Simulator
from agiletrack.core.state import PHI, POS, PSI, THETA, X, Y
from agiletrack.experiments.runner import write_log_csv
from agiletrack.hardware.protocol import (  # noqa: F401  (re-exported: the sitl's wire names)
    DEFAULT_HOST,
    DEFAULT_PORT,
    POSE_MAGIC,
    POSE_PORT_OFFSET,
    POSE_RENEW_S,
    POSE_STRUCT,
    POSE_SUBSCRIBE,
    POSE_SUBSCRIPTION_S,
    POSE_UNSUBSCRIBE,
    Pose,
    PoseFlag,
    euler_to_quat,
    pack_pose,
    quat_to_euler,
    unpack_pose,
)

# CRTP (cflib.crtp.crtpstack.CRTPPort) and the services' command bytes
PORT_PARAM, PORT_COMMANDER, PORT_MEM, PORT_LOG = 0x02, 0x03, 0x04, 0x05
PORT_COMMANDER_GENERIC, PORT_PLATFORM, PORT_LINKCTRL = 0x07, 0x0D, 0x0F
# arming: the supervisor port's command (2026.08 src/modules/interface/crtp.h:50,
# crtp_supervisor.c) and the platform port's legacy one (cflib, for protocol < 12)
PORT_SUPERVISOR, CMD_ARM_SYSTEM, PLATFORM_REQUEST_ARMING = 0x09, 0x01, 0x01
NULL_HEADER = 0xFF
PROTOCOL_VERSION = 10
LINK_SOURCE_TEXT = b"Bitcraze Crazyflie"
TOC_INFO_V1, TOC_ITEM_V1, TOC_ITEM_V2, TOC_INFO_V2 = 1, 0, 2, 3
LOG_CREATE, LOG_APPEND, LOG_DELETE, LOG_START, LOG_STOP, LOG_RESET = 0, 1, 2, 3, 4, 5
LOG_CREATE_V2, LOG_APPEND_V2 = 6, 7
LOG_MAX_PACKETS, LOG_MAX_OPS = 16, 128
RPYT_STRUCT = struct.Struct("<fffH")
GENERIC_TYPE_STOP = 0
META_NOTIFY_SETPOINT_STOP = 0

# the thesis preset's commander (module docstring): its watchdog times, and the current
# firmware's thrust rules that the sitl puts in front of the thesis model
WDT_TIMEOUT_STABILIZE_S = THESIS.level_off_after_s
WDT_TIMEOUT_SHUTDOWN_S = THESIS.shutdown_after_s
MIN_THRUST_PWM = CURRENT.thrust_off_max_raw + 1
MAX_THRUST_PWM = CURRENT.thrust_max_raw
# current: "flying" while a motor ran within this long (2026.08 src/modules/src/supervisor.c:56,
# IS_FLYING_HYSTERESIS_THRESHOLD, and 278-301); not a preset field
IS_FLYING_HYSTERESIS_S = 2.0

PREROLL_S = 1.0  # motors spin down on the ground before the link opens

# Hardening (docs/hardware.md#the-virtual-crazyflie), decisions:
# pose subscriptions lapse (protocol.POSE_SUBSCRIPTION_S) unless renewed, and are capped
MAX_POSE_SUBSCRIBERS = 8  # per vehicle; more are refused (and logged)
# the controlling client (the peer whose packet opened the link) is released after this long
# without a packet from it: the firmware's own shutdown watchdog time (2 s)
CLIENT_TIMEOUT_S = CURRENT.shutdown_after_s
EVENTS_MAX = 1000  # events kept per vehicle (the first ones and a count of the rest)
REFUSALS_LOGGED = 10  # refused peers logged per vehicle; the rest are counted
RTT_WINDOW = 10_000  # setpoint round trips kept per vehicle (the newest)

# (group, name, type code of cflib's ParamTocElement, read-only); value = vehicle index or 0
PARAM_UINT8 = 0x08
PARAM_RO = 0x40
PARAMS = (("sitl", "vehicle", True), ("commander", "enHighLevel", False))


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) is this machine's loopback only: a name
    counts if every address it resolves to is a loopback one."""
    import ipaddress
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except (OSError, UnicodeError, ValueError):  # a malformed name ("a..b") is UnicodeError
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def _header(port: int, channel: int) -> int:
    return ((port & 0x0F) << 4) | 0x0C | (channel & 0x03)


# ------------------------------------------------------------------ commander
def commander_thrust_rules(firmware: FirmwarePreset) -> tuple[int, int]:
    """``(thrust_off_max_raw, thrust_max_raw)`` of the commander the sitl runs under
    ``firmware``: the preset's own; for ``thesis`` (a model without a commander: 0 and
    65535) the current firmware's, which the sitl has always put in front of it."""
    rules = CURRENT if firmware.name is FirmwareName.THESIS else firmware
    return rules.thrust_off_max_raw, rules.thrust_max_raw


class Commander:
    """The commander of one vehicle under the firmware preset ``firmware`` (a
    :class:`~agiletrack.core.presets.FirmwarePreset` or its name; ``thesis`` by
    default): thrust lock, thrust limits, setpoint watchdog, and for ``current`` the
    supervisor's lock until restart (the module docstring gives the sources).

    Setpoints are stored in the simulator's convention (pitch positive = nose
    down, i.e. the wire value negated back); times are the server's clock [s].
    ``max_thrust_received`` is the largest packet thrust, ``max_thrust_applied`` the
    largest thrust the commander passed on (0 while locked).
    """

    def __init__(self, firmware: FirmwarePreset | str = THESIS) -> None:
        self.firmware = f = firmware_preset(firmware)
        self.level_off_after_s = f.level_off_after_s
        self.shutdown_after_s = f.shutdown_after_s
        self.thrust_off_max_raw, self.thrust_max_raw = commander_thrust_rules(f)
        self.lock_until_reboot = f.lock_until_reboot
        self.sp = np.zeros(4)  # last accepted setpoint, sim convention
        self.t_last_s = -math.inf
        self.thrust_locked = True
        self.priority_disabled = True  # thesis: the lock closes again on the next packet
        self.locked_until_restart = False  # current: the supervisor's Locked state
        # no thrust until an arming request where the build needs one (the motors'
        # spin-up check after it is not modelled)
        self.requires_arming = f.requires_arming
        self.armed = False
        self.t_motors_s = -math.inf  # current: the last time thrust was in force
        self.n_setpoints = 0
        self.max_thrust_received = 0
        self.max_thrust_applied = 0.0

    @property
    def _kind(self) -> FirmwareName:
        return self.firmware.name

    def _thrust(self, thrust: int) -> float:
        """The thrust rules with the lock open: ``<= thrust_off_max_raw`` is 0, above
        ``thrust_max_raw`` is ``thrust_max_raw``."""
        if thrust <= self.thrust_off_max_raw:
            return 0.0
        return float(min(thrust, self.thrust_max_raw))

    def on_rpyt(self, roll_deg: float, pitch_wire_deg: float, yawrate_deg_s: float,
                thrust: int, now_s: float) -> None:
        kind = self._kind
        if kind is FirmwareName.THESIS and self.priority_disabled:
            self.thrust_locked = True
        if thrust == 0 and not self.locked_until_restart:
            self.thrust_locked = False
        unarmed = self.requires_arming and not self.armed
        applied = 0.0 if self.thrust_locked or unarmed else self._thrust(thrust)
        self.sp[:] = (roll_deg, -pitch_wire_deg, yawrate_deg_s, applied)
        self.t_last_s = now_s
        self.priority_disabled = False
        self.n_setpoints += 1
        self.max_thrust_received = max(self.max_thrust_received, int(thrust))
        self.max_thrust_applied = max(self.max_thrust_applied, applied)

    def on_arming(self, arm: bool) -> None:
        """An arming request (cflib's ``supervisor.send_arming_request``): arms or disarms a
        vehicle that needs it; the others ignore it, as their auto-arming firmware does."""
        if self.requires_arming:
            self.armed = bool(arm)

    def on_stop(self, now_s: float) -> None:
        """Commander-generic ``STOP``: the zero setpoint now (no such port in legacy-2015)."""
        if self._kind is FirmwareName.LEGACY_2015:
            return
        self.sp[:] = 0.0
        self.t_last_s = now_s
        self.priority_disabled = False

    def on_notify_stop(self, remain_valid_ms: int, now_s: float) -> None:
        """Notify-setpoint-stop: thesis moves the watchdog's time stamp so that the
        shutdown falls ``remain_valid_ms`` later; current only relaxes the priority
        (no effect here); legacy-2015 has no such packet."""
        if self._kind is FirmwareName.THESIS:
            self.t_last_s = now_s - max(self.shutdown_after_s - remain_valid_ms / 1e3, 0.0)

    def _was_flying(self) -> bool:
        """current: the supervisor was in Flying when the level-off began (a motor ran
        within IS_FLYING_HYSTERESIS_S before it), so it went to WarningLevelOut."""
        return self.t_motors_s > self.t_last_s + self.level_off_after_s - IS_FLYING_HYSTERESIS_S

    def in_force(self, now_s: float) -> tuple[np.ndarray, PoseFlag]:
        """The setpoint the stabiliser uses now, and the watchdog flags."""
        kind = self._kind
        if self.locked_until_restart:
            return np.zeros(4), PoseFlag.WDT_SHUTDOWN
        age = now_s - self.t_last_s
        if age > self.shutdown_after_s:
            if kind is FirmwareName.THESIS:
                self.priority_disabled = True
            elif kind is FirmwareName.LEGACY_2015:
                self.sp[:] = 0.0  # commander.c:107-113 clear the stored setpoint
                self.thrust_locked = True
            elif self.lock_until_reboot and self._was_flying():
                self.locked_until_restart = True
                self.thrust_locked = True
            return np.zeros(4), PoseFlag.WDT_SHUTDOWN
        if age > self.level_off_after_s:
            if kind is FirmwareName.THESIS:
                self.priority_disabled = True
            sp = self.sp.copy()
            sp[0:3] = 0.0
            flags = PoseFlag.WDT_LEVEL
        else:
            sp = self.sp.copy()
            flags = PoseFlag.NONE
        if sp[3] > 0:
            self.t_motors_s = now_s
        return sp, flags


# ------------------------------------------------------------------ CRTP service
def _toc_entries() -> list[bytes]:
    out = []
    for group, name, ro in PARAMS:
        meta = PARAM_UINT8 | (PARAM_RO if ro else 0)
        out.append(bytes([meta]) + group.encode() + b"\0" + name.encode() + b"\0")
    return out


PARAM_TOC = _toc_entries()
PARAM_TOC_CRC = zlib.crc32(b"".join(PARAM_TOC))
LOG_TOC_CRC = zlib.crc32(b"agiletrack-sitl-log-toc-empty")
LOG_MAX_S = 600.0  # decision: --log keeps the last 10 min (about 60 MB held, 130 MB to write)


@dataclass
class VehicleLink:
    """Per-vehicle sockets, commander and statistics."""

    index: int
    crtp: socket.socket
    pose: socket.socket
    commander: Commander = field(default_factory=Commander)
    params: list = field(default_factory=list)
    subscribers: dict = field(default_factory=dict)  # address -> expiry (server clock) [s]
    client: tuple | None = None  # the controlling peer
    client_last_s: float = -math.inf  # its last packet (server clock)
    refused: dict = field(default_factory=dict)  # other peers -> packets refused
    nonfinite: int = 0  # setpoints refused for a non-finite field
    pose_refused: int = 0  # subscriptions refused (over MAX_POSE_SUBSCRIBERS)
    events_dropped: int = 0
    pose_fault: bool = False
    pose_offset: bool = False
    last_flags: PoseFlag = PoseFlag.THRUST_LOCKED
    events: list = field(default_factory=list)
    # setpoint arrival after the last pose sent, the newest RTT_WINDOW
    rtt_ms: collections.deque = field(default_factory=lambda: collections.deque(maxlen=RTT_WINDOW))
    t_first_thrust_s: float | None = None
    reported_lock: bool = False


def handle_crtp(v: VehicleLink, data: bytes, now_s: float) -> list[bytes]:
    """Answer one CRTP packet of vehicle ``v``; returns the replies."""
    if not data:
        return []
    h = data[0]
    if h == NULL_HEADER:
        return [bytes([NULL_HEADER])]
    port, ch, pl = (h >> 4) & 0x0F, h & 0x03, data[1:]
    if port == PORT_COMMANDER and ch == 0 and len(pl) == RPYT_STRUCT.size:
        roll, pitch_wire, yawrate, thrust = RPYT_STRUCT.unpack(pl)
        if not (math.isfinite(roll) and math.isfinite(pitch_wire) and math.isfinite(yawrate)):
            # the firmware flies it (module doc, "Non-finite setpoints"); the sitl cannot
            # fly undefined behaviour: it keeps the setpoint in force and says so
            v.nonfinite += 1
            return []
        v.commander.on_rpyt(roll, pitch_wire, yawrate, thrust, now_s)
        return []
    if port == PORT_COMMANDER_GENERIC and pl:
        if ch == 0 and pl[0] == GENERIC_TYPE_STOP:
            v.commander.on_stop(now_s)
            v.client = None  # the controller's STOP (fly's last packet) frees the vehicle
        elif ch == 1 and pl[0] == META_NOTIFY_SETPOINT_STOP and len(pl) >= 5:
            v.commander.on_notify_stop(struct.unpack("<I", pl[1:5])[0], now_s)
        return []
    if port == PORT_LINKCTRL:
        if ch == 0:
            return [data]
        if ch == 1:
            return [bytes([_header(PORT_LINKCTRL, 1)]) + LINK_SOURCE_TEXT]
        return []
    if (port == PORT_SUPERVISOR and ch == 1 and len(pl) >= 2 and pl[0] == CMD_ARM_SYSTEM) or (
            port == PORT_PLATFORM and ch == 0 and len(pl) >= 2
            and pl[0] == PLATFORM_REQUEST_ARMING):
        v.commander.on_arming(bool(pl[1]))
        return []
    if port == PORT_PLATFORM and ch == 1 and pl:
        if pl[0] == 0:
            return [bytes([_header(PORT_PLATFORM, 1), 0, PROTOCOL_VERSION])]
        return [bytes([_header(PORT_PLATFORM, 1), pl[0]]) + b"agiletrack-sitl"]
    if port == PORT_MEM and ch == 0 and pl and pl[0] == 1:
        return [bytes([_header(PORT_MEM, 0), 1, 0])]
    if port == PORT_LOG:
        return _handle_log(ch, pl)
    if port == PORT_PARAM:
        return _handle_param(v, ch, pl)
    return []


def _toc_reply(port: int, pl: bytes, entries: list[bytes], crc: int, extra: bytes) -> list[bytes]:
    hdr = bytes([_header(port, 0)])
    if pl[0] == TOC_INFO_V2:
        return [hdr + bytes([TOC_INFO_V2]) + struct.pack("<HI", len(entries), crc) + extra]
    if pl[0] == TOC_INFO_V1:
        return [hdr + bytes([TOC_INFO_V1]) + struct.pack("<BI", len(entries), crc) + extra]
    if pl[0] == TOC_ITEM_V2 and len(pl) >= 3:
        i = pl[1] | (pl[2] << 8)
        if i < len(entries):
            return [hdr + bytes([TOC_ITEM_V2]) + struct.pack("<H", i) + entries[i]]
    if pl[0] == TOC_ITEM_V1 and len(pl) >= 2 and pl[1] < len(entries):
        return [hdr + bytes([TOC_ITEM_V1, pl[1]]) + entries[pl[1]]]
    return []


def _handle_log(ch: int, pl: bytes) -> list[bytes]:
    if not pl:
        return []
    if ch == 0:
        return _toc_reply(PORT_LOG, pl, [], LOG_TOC_CRC, bytes([LOG_MAX_PACKETS, LOG_MAX_OPS]))
    if ch == 1:
        hdr = bytes([_header(PORT_LOG, 1)])
        cmd = pl[0]
        block = pl[1] if len(pl) > 1 else 0
        if cmd == LOG_RESET:
            return [hdr + bytes([LOG_RESET, 0, 0])]
        if cmd in (LOG_CREATE, LOG_CREATE_V2, LOG_APPEND, LOG_APPEND_V2):
            return [hdr + bytes([cmd, block, errno.ENOENT])]
        if cmd in (LOG_START, LOG_STOP, LOG_DELETE):
            return [hdr + bytes([cmd, block, errno.ENOENT if cmd == LOG_START else 0])]
    return []


def _handle_param(v: VehicleLink, ch: int, pl: bytes) -> list[bytes]:
    if not pl:
        return []
    if ch == 0:
        return _toc_reply(PORT_PARAM, pl, PARAM_TOC, PARAM_TOC_CRC, b"")
    if ch in (1, 2) and len(pl) >= 2:
        i = pl[0] | (pl[1] << 8)
        if i >= len(v.params):
            return []
        if ch == 2 and len(pl) >= 3 and not PARAMS[i][2]:
            v.params[i] = pl[2]
        if ch == 1:
            return [bytes([_header(PORT_PARAM, 1)]) + pl[:2] + bytes([0, v.params[i]])]
        return [bytes([_header(PORT_PARAM, 2)]) + pl[:2] + bytes([v.params[i]])]
    return []


# ------------------------------------------------------------------ server
class VirtualCrazyflies:
    """``n`` virtual Crazyflies on consecutive UDP ports, stepped in real time.

    Vehicle ``i`` answers CRTP on ``port + i`` and streams its pose from
    ``port + i + POSE_PORT_OFFSET``; it starts on the ground at
    ``start_m + i * (0, spacing_m)``, motors stopped.  The vehicles run
    ``config.firmware`` (the simulator's attitude stack and :class:`Commander`'s
    rules; ``config`` default: ``SimConfig()``, the thesis preset).  ``pose_loss_after_s``
    (fault injection) stops every vehicle's pose stream that many seconds after
    its motors first receive thrust; ``pose_offset_after_s`` likewise shifts the
    streamed position by ``pose_offset_m`` (a motion-capture glitch).
    ``on_event(vehicle, t_s, text)`` is called for each event (unlock, first
    thrust, watchdog, lock until restart, crash, pose fault, collision).  ``seed``: the
    draw of the plant model ``config.plant`` and its sensing noise (module doc).
    ``ground_xy_m`` (``(n, 2)``): where each vehicle stands instead (``sitl --layout
    swarm``).  ``obstacles`` (an :class:`~agiletrack.experiments.avoid.ObstacleField`):
    vertical cylinders the vehicles may hit; a vehicle's true centre closer than
    ``vehicle_radius_m`` to a cylinder's surface is a collision, an event when the contact
    begins and counted in the summary (the simulation flies on: a contact's dynamics are
    not modelled).
    """

    def __init__(self, n: int = 1, *, host: str = DEFAULT_HOST,  # noqa: PLR0913
                 port: int = DEFAULT_PORT,
                 start_m=(0.0, 0.0), spacing_m: float = 0.5, config=None,
                 pose_loss_after_s: float | None = None, pose_offset_after_s: float | None = None,
                 pose_offset_m=(0.0, 0.0, 0.0), log: bool = False, on_event=None,
                 seed: int = 0, ground_xy_m=None, obstacles=None,
                 vehicle_radius_m: float | None = None):
        if n < 1:
            raise ConfigError(f"sitl: number of vehicles must be >= 1, got {n}")
        if not (port >= 1 and port + n - 1 + POSE_PORT_OFFSET <= 65535):
            raise ConfigError(f"sitl: port {port}: the ports {port}..{port + n - 1} and their pose "
                             f"ports (+{POSE_PORT_OFFSET}) must lie in 1..65535")
        self.n = n
        self.host = host
        self.port = port
        self.config = config if config is not None else SimConfig()
        self.pose_loss_after_s = pose_loss_after_s
        self.pose_offset_after_s = pose_offset_after_s
        self.pose_offset_m = np.asarray(pose_offset_m, dtype=float)
        if self.pose_offset_m.shape != (3,) or not np.all(np.isfinite(self.pose_offset_m)):
            raise ConfigError("sitl: the pose offset must be 3 finite numbers [m]")
        self.on_event = on_event
        start = np.zeros((n, 3))
        if ground_xy_m is not None:
            g = np.asarray(ground_xy_m, dtype=float)
            if g.shape != (n, 2) or not np.all(np.isfinite(g)):
                raise ConfigError(f"sitl: the ground positions must be ({n}, 2) finite "
                                  f"numbers, got shape {g.shape}")
            start[:, X], start[:, Y] = g[:, 0], g[:, 1]
        else:
            start[:, X] = float(start_m[0])
            start[:, Y] = float(start_m[1]) + spacing_m * np.arange(n)
        self.obstacles = obstacles
        if vehicle_radius_m is None:
            from agiletrack.experiments.avoid import AvoidConfig
            vehicle_radius_m = AvoidConfig().vehicle_radius_m
        self.vehicle_radius_m = float(vehicle_radius_m)
        self._in_contact = np.zeros(n, dtype=bool)
        self.collisions = np.zeros(n, dtype=int)
        self.min_clearance_m = np.full(n, np.inf)
        self.seed = seed
        self.sim = Simulator(n, self.config, seed=seed)
        self.sim.reset(start)
        zero = np.zeros((n, 4))
        for _ in range(round(PREROLL_S * self.config.control_hz)):
            self.sim.step(zero)  # the hover PWM of reset() decays to a standstill
        self.vehicles: list[VehicleLink] = []
        try:
            for i in range(n):
                a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self.vehicles.append(VehicleLink(i, a, b, Commander(self.config.firmware),
                                                 params=[i if ro else 0 for *_, ro in PARAMS]))
                a.bind((host, port + i))
                b.bind((host, port + i + POSE_PORT_OFFSET))
                a.setblocking(False)
                b.setblocking(False)
        except OSError as e:
            self.close()
            raise OSError(f"sitl: cannot listen on {host} port {port + len(self.vehicles) - 1} "
                          f"or its pose port: {e.strerror or e}") from None
        self._log = log
        # vehicle 0 only (what write_log writes), the last LOG_MAX_S seconds
        self._log_x: collections.deque = collections.deque(maxlen=self._log_max_steps())
        self._log_sp: collections.deque = collections.deque(maxlen=self._log_max_steps())
        self._log_dropped = 0
        self.seq = 0
        self.overruns = 0

    @property
    def t_s(self) -> float:
        """Simulated time since the link opened [s]."""
        return self.seq * self.config.control_dt_s

    def uris(self) -> list[str]:
        return [f"udp://{self.host}:{self.port + i}" for i in range(self.n)]

    def close(self) -> None:
        for v in self.vehicles:
            v.crtp.close()
            v.pose.close()

    def _event(self, v: VehicleLink, text: str) -> None:
        if len(v.events) < EVENTS_MAX:
            v.events.append({"t_s": round(self.t_s, 4), "event": text})
        else:
            v.events_dropped += 1
        if self.on_event is not None:
            self.on_event(v.index, self.t_s, text)

    def _controller_of(self, v: VehicleLink, addr, now_s: float) -> bool:
        """Whether a commander packet from ``addr`` may reach vehicle ``v``: the peer
        whose commander packet came first controls it until it sends ``STOP`` or nothing
        for CLIENT_TIMEOUT_S; any other peer's commander packets meanwhile are refused
        (the first from each logged).  Link, parameter and log packets are anyone's."""
        if (v.client is None or addr == v.client
                or now_s - v.client_last_s > CLIENT_TIMEOUT_S):
            if v.client is not None and addr != v.client:
                self._event(v, f"link: {v.client[0]}:{v.client[1]} silent for "
                               f"{CLIENT_TIMEOUT_S:g} s; {addr[0]}:{addr[1]} controls now")
            v.client, v.client_last_s = addr, now_s
            return True
        n = v.refused.get(addr, 0)
        if n == 0 and len(v.refused) < REFUSALS_LOGGED:
            self._event(v, f"link: refused {addr[0]}:{addr[1]}, the vehicle is controlled by "
                           f"{v.client[0]}:{v.client[1]}")
        if addr in v.refused or len(v.refused) < EVENTS_MAX:  # bounded: the first peers
            v.refused[addr] = n + 1
        return False

    def _drain(self, v: VehicleLink, now_s: float, t_pose_s: float) -> None:
        while True:
            try:
                data, addr = v.crtp.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            port = (data[0] >> 4) & 0x0F if data and data[0] != NULL_HEADER else None
            steers = port in (PORT_COMMANDER, PORT_COMMANDER_GENERIC)
            if steers and not self._controller_of(v, addr, now_s):
                continue
            before, bad = v.commander.n_setpoints, v.nonfinite
            for reply in handle_crtp(v, data, now_s):
                with contextlib.suppress(OSError):
                    v.crtp.sendto(reply, addr)
            if v.commander.n_setpoints != before:
                v.rtt_ms.append((now_s - t_pose_s) * 1e3)
            if v.nonfinite != bad and (bad < 10 or v.nonfinite % 1000 == 0):
                self._event(v, f"non-finite setpoint refused ({v.nonfinite} so far): the "
                               "firmware has no check and would fly it into its attitude "
                               "PIDs; the setpoint in force is kept")
        while True:
            try:
                data, addr = v.pose.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if data == POSE_SUBSCRIBE:
                if addr in v.subscribers or len(v.subscribers) < MAX_POSE_SUBSCRIBERS:
                    v.subscribers[addr] = now_s + POSE_SUBSCRIPTION_S
                else:
                    v.pose_refused += 1
                    if v.pose_refused <= REFUSALS_LOGGED:
                        more = "; more are counted" if v.pose_refused == REFUSALS_LOGGED else ""
                        self._event(v, f"pose: refused a subscription from {addr[0]}:{addr[1]} "
                                       f"({MAX_POSE_SUBSCRIBERS} already{more})")
            elif data == POSE_UNSUBSCRIBE:
                v.subscribers.pop(addr, None)

    def _step(self, now_s: float) -> None:
        sp = np.zeros((self.n, 4))
        flags = [PoseFlag.NONE] * self.n
        for v in self.vehicles:
            sp[v.index], flags[v.index] = v.commander.in_force(now_s)
        if self._log:
            obs, lx, lsp = self.sim.step(sp, log=True)
            if len(self._log_x) == self._log_x.maxlen:
                self._log_dropped += lx.shape[0]
            self._log_x.append(lx[:, :1].copy())
            self._log_sp.append(lsp[:, :1].copy())
        else:
            obs = self.sim.step(sp)
        self.seq += 1
        if self.obstacles is not None:
            self._collisions(self.sim.state)
        # the pose streamed: the plant model's observation (its sensing), else the truth
        x = obs if self.sim.plant is not None else self.sim.state
        q = euler_to_quat(x[:, PHI], x[:, THETA], x[:, PSI])
        t = self.t_s
        for v in self.vehicles:
            i = v.index
            c = v.commander
            f = flags[i]
            if sp[i, 3] > 0:
                f |= PoseFlag.MOTORS_ON
            if c.thrust_locked:
                f |= PoseFlag.THRUST_LOCKED
            if self.sim.status[i] != ExitStatus.FLYING:
                f |= PoseFlag.CRASHED
            self._events_for(v, f, sp[i])
            v.last_flags = f
            if (self.pose_loss_after_s is not None and v.t_first_thrust_s is not None
                    and not v.pose_fault and t - v.t_first_thrust_s >= self.pose_loss_after_s):
                v.pose_fault = True
                self._event(v, "pose stream stopped (fault injection)")
            if v.pose_fault:
                continue
            pos = x[i, POS]
            if (self.pose_offset_after_s is not None and v.t_first_thrust_s is not None
                    and t - v.t_first_thrust_s >= self.pose_offset_after_s):
                if not v.pose_offset:
                    v.pose_offset = True
                    self._event(v, f"pose stream offset by {self.pose_offset_m.tolist()} m "
                                   "(fault injection)")
                pos = pos + self.pose_offset_m
            pkt = pack_pose(i, f, self.seq, t, pos, q[i])
            for addr, expiry in list(v.subscribers.items()):
                if now_s > expiry:  # not renewed: lapsed
                    del v.subscribers[addr]
                    continue
                try:
                    v.pose.sendto(pkt, addr)
                except OSError:
                    v.subscribers.pop(addr, None)

    def _collisions(self, state) -> None:
        """Contacts of the true positions with the obstacles (class docstring)."""
        f = self.obstacles
        if not f.centers_m.size:
            return
        d = f.surface_distances_m(state[:, 0:2]) - self.vehicle_radius_m  # (n, M)
        near = d.min(axis=1)
        self.min_clearance_m = np.minimum(self.min_clearance_m, near)
        for v in self.vehicles:
            i = v.index
            hit = bool(near[i] < 0)
            if hit and not self._in_contact[i]:
                self.collisions[i] += 1
                k = int(np.argmin(d[i]))
                c = f.centers_m[k]
                self._event(v, f"collision with obstacle {k} at ({c[0]:.2f}, {c[1]:.2f}) m "
                               f"(centre {-near[i] * 100:.1f} cm inside the contact distance)")
            self._in_contact[i] = hit

    def _events_for(self, v: VehicleLink, f: PoseFlag, sp) -> None:
        old = v.last_flags
        if PoseFlag.THRUST_LOCKED in old and PoseFlag.THRUST_LOCKED not in f:
            self._event(v, "thrust unlocked")
        if PoseFlag.MOTORS_ON in f and v.t_first_thrust_s is None:
            v.t_first_thrust_s = self.t_s
            self._event(v, f"first thrust ({sp[3]:.0f})")
        c = v.commander
        if PoseFlag.WDT_LEVEL in f and PoseFlag.WDT_LEVEL not in old:
            self._event(v, f"watchdog: no setpoint for {c.level_off_after_s:g} s, levelling off")
        if (PoseFlag.WDT_SHUTDOWN in f and PoseFlag.WDT_SHUTDOWN not in old
                and c.n_setpoints):
            self._event(v, f"watchdog: no setpoint for {c.shutdown_after_s:g} s, motors stopped")
        if c.locked_until_restart and not v.reported_lock:
            v.reported_lock = True
            self._event(v, "supervisor: locked until restart (the firmware's \"Locked, reboot "
                           "required\"); no setpoint unlocks it, restart the sitl")
        if PoseFlag.MOTORS_ON in old and PoseFlag.MOTORS_ON not in f:
            self._event(v, "motors stopped")
        if PoseFlag.CRASHED in f and PoseFlag.CRASHED not in old:
            self._event(v, "crashed")

    def serve(self, *, duration_s: float | None = None, should_stop=None, on_ready=None) -> dict:
        """Run in real time until ``should_stop()`` is true or ``duration_s`` has
        passed; returns :meth:`summary`."""
        dt = self.config.control_dt_s
        t0 = time.perf_counter()
        next_tick = t0 + dt
        t_pose = t0
        socks = [s for v in self.vehicles for s in (v.crtp, v.pose)]
        if on_ready is not None:
            on_ready(self.uris())
        while True:
            now = time.perf_counter()
            if should_stop is not None and should_stop():
                break
            if duration_s is not None and now - t0 >= duration_s:
                break
            timeout = next_tick - now
            if timeout > 0:
                with contextlib.suppress(InterruptedError):
                    select.select(socks, [], [], timeout)
            now = time.perf_counter()
            for v in self.vehicles:
                self._drain(v, now, t_pose)
            if now >= next_tick:
                self._step(now)
                t_pose = time.perf_counter()
                next_tick += dt
                if now - next_tick > 5 * dt:  # far behind (machine stalled): resynchronise
                    self.overruns += 1
                    next_tick = now + dt
        return self.summary()

    def summary(self) -> dict:
        x = self.sim.state
        out = []
        for v in self.vehicles:
            c = v.commander
            rtt = np.asarray(v.rtt_ms)
            out.append({
                "vehicle": v.index, "uri": self.uris()[v.index],
                "setpoints": c.n_setpoints, "max_thrust_received": c.max_thrust_received,
                "max_thrust_applied": c.max_thrust_applied,
                "motors_on": PoseFlag.MOTORS_ON in v.last_flags,
                "locked_until_restart": c.locked_until_restart,
                "crashed": PoseFlag.CRASHED in v.last_flags,
                "position_m": [float(a) for a in x[v.index, POS]],
                "events": v.events, "events_dropped": v.events_dropped,
                "nonfinite_setpoints": v.nonfinite,
                "refused_packets": int(sum(v.refused.values())),
                "refused_pose_subscriptions": v.pose_refused,
                "pose_subscribers": len(v.subscribers),
                "setpoint_after_pose_ms": ({"median": float(np.median(rtt)),
                                            "p99": float(np.percentile(rtt, 99)),
                                            "n": int(rtt.size)} if rtt.size else None),
            })
            if self.obstacles is not None:
                mc = float(self.min_clearance_m[v.index])
                out[-1]["collisions"] = int(self.collisions[v.index])
                out[-1]["min_clearance_m"] = mc if math.isfinite(mc) else None
        plant = self.config.plant
        doc = {"t_s": round(self.t_s, 4), "vehicle": self.config.params.vehicle.value,
               "firmware": self.config.firmware.name.value,
               "plant": plant_record(plant, self.seed),
               "overruns": self.overruns, "vehicles": out}
        if self.obstacles is not None:
            doc["obstacles"] = int(self.obstacles.centers_m.shape[0])
            doc["vehicle_radius_m"] = self.vehicle_radius_m
            doc["collisions"] = int(self.collisions.sum())
        return doc

    def _log_max_steps(self) -> int:
        return round(LOG_MAX_S * self.config.control_hz)

    def write_log(self, path) -> None:
        """Vehicle 0's per-physics-step log over the last ``LOG_MAX_S`` seconds (at
        most), in ``track --log``'s CSV format (``t`` from the session's start)."""
        if not self._log_x:
            lx = np.zeros((0, 1, 16))
            lsp = np.zeros((0, 1, 4))
        else:
            lx, lsp = np.concatenate(self._log_x), np.concatenate(self._log_sp)
        t = (self._log_dropped + np.arange(1, lx.shape[0] + 1)) * self.config.dt_s
        write_log_csv({"t_s": t, "x": lx, "setpoint": lsp}, path, self.config.params, 0)
