"""Batched, multi-rate Crazyflie simulator: physics + firmware stack.

The compiled core, :func:`advance`, steps ``N`` vehicles for ``n_ticks`` physics
ticks under a held radio setpoint ``(N, 4)``.  One tick is one fixed RK4 step of
``1/physics_hz`` seconds.  At the start of tick ``k`` (global count) the
attitude loop runs if ``k % attitude_div == 0`` and the rate loop + mixer if
``k % rate_div == 0``; the motor command is held (zero-order hold) until the
next rate update.  Vehicle ``i`` only ever reads and writes row ``i``, so a batch
of ``N`` gives, bit for bit, what ``N`` separate runs give; the parallel and the
serial kernels share the per-vehicle code.

Physics rate: 500 Hz by default (RK4, the rate loop's own rate); the step-size
convergence test and ``bench`` show that 1000 Hz changes tracking RMS by far less
than 1 %.

:class:`Simulator` is the thin object layer users hold; it knows nothing about
trackers: it takes setpoints and returns states.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from agiletrack.core import _jit  # noqa: F401  (kernel cache location; before any @njit)
from agiletrack.core import dynamics as dyn
from agiletrack.core import firmware as fwm
from agiletrack.core._jit import leaf, row_kernel
from agiletrack.core.errors import ConfigError
from agiletrack.core.params import CRAZYFLIE, CrazyflieParams
from agiletrack.core.plant import NOMINAL, PlantDraw, PlantModel, plant_model
from agiletrack.core.presets import THESIS, FirmwarePreset, default_firmware, firmware_preset
from agiletrack.core.state import ATT, MOTOR_PWM, N_STATE, POS, PSI, RATES, VEL, Z
from agiletrack.core.units import motor_rpm


class ExitStatus(enum.IntEnum):
    """Per-vehicle termination reason (stored as int8 in ``Simulator.status``)."""

    FLYING = 0
    CRASHED = 1  # touched the ground faster than ``crash_speed_m_s``; frozen there
    NONFINITE = 2  # the state became NaN/inf (diverged); frozen at the last finite state


@leaf
def tick_once(s, f, pwm, sp, tick, dt, att_div, rate_div, P, G, work):
    """One physics tick of one vehicle: the firmware loops due at ``tick``
    (:func:`~agiletrack.core.firmware.firmware_tick`; ``rate_div`` is the physics
    ticks per rate-loop cycle, or per main-loop tick for ``current``), then one RK4
    step under the held motor command.  Returns (attitude ran, rate ran).

    ``pwm`` is the view ``f[FW_PWM1:FW_PWM4 + 1]``, made once by the caller (a
    view made here, every tick, costs two atomic reference-count updates)."""
    att, rate = fwm.firmware_tick(s, f, sp, tick, att_div, rate_div, G, P)
    dyn.rk4_step(s, pwm, dt, P, work)
    return att, rate


@leaf
def _advance_one(i, X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P2, G, status, counts, work,
                 log_x, log_cmd, do_log, radio, ev_n, ev_tick, ev_sp, last_rx, wdt):
    if status[i] != 0:
        if do_log:
            for k in range(n_ticks):
                for j in range(dyn.N_INTEGRATED):
                    log_x[k, i, j] = X[i, j]
                for j in range(4):
                    log_cmd[k, i, j] = sp[i, j]
        return
    s = X[i]
    f = fw[i]
    pwm = f[fwm.FW_PWM1:fwm.FW_PWM4 + 1]
    spi = sp[i]
    w = work[i]
    backup = w[5]
    P = P2[i]
    e = 0
    for k in range(n_ticks):
        if radio:  # the plant's radio link: setpoints arriving now, the commander's watchdog
            while e < ev_n[i] and ev_tick[i, e] == k:
                for j in range(4):
                    spi[j] = ev_sp[i, e, j]
                last_rx[i] = tick0[i] + k
                e += 1
            age = tick0[i] + k - last_rx[i]
            if age > wdt[1]:
                for j in range(4):
                    spi[j] = 0.0
            elif age > wdt[0]:
                for j in range(3):
                    spi[j] = 0.0
        for j in range(dyn.N_INTEGRATED):
            backup[j] = s[j]
        att, rate = tick_once(s, f, pwm, spi, tick0[i] + k, dt, att_div, rate_div, P, G, w)
        if att:
            counts[i, 0] += 1
        if rate:
            counts[i, 1] += 1
        finite = True
        for j in range(dyn.N_INTEGRATED):
            if not np.isfinite(s[j]):
                finite = False
        if not finite:
            for j in range(dyn.N_INTEGRATED):
                s[j] = backup[j]
            status[i] = 2
        elif dyn.ground_contact(s, P):
            status[i] = 1
        if do_log:
            for j in range(dyn.N_INTEGRATED):
                log_x[k, i, j] = s[j]
            for j in range(4):
                log_cmd[k, i, j] = spi[j]
        if status[i] != 0:
            if do_log:
                for kk in range(k + 1, n_ticks):
                    for j in range(dyn.N_INTEGRATED):
                        log_x[kk, i, j] = s[j]
                    for j in range(4):
                        log_cmd[kk, i, j] = spi[j]
            return


@njit(cache=True, parallel=True)
def _advance_parallel(chunk, X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P2, G, status,
                      counts, work, log_x, log_cmd, do_log, radio, ev_n, ev_tick, ev_sp, last_rx,
                      wdt):
    n = X.shape[0]
    for b in prange((n + chunk - 1) // chunk):  # whole rows a task: one reference count each
        _advance_rows(b * chunk, min(n, (b + 1) * chunk), X, fw, sp, tick0, n_ticks, dt, att_div,
                      rate_div, P2, G, status, counts, work, log_x, log_cmd, do_log, radio, ev_n,
                      ev_tick, ev_sp, last_rx, wdt)


@leaf
def _advance_rows(lo, hi, X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P2, G, status, counts,
                  work, log_x, log_cmd, do_log, radio, ev_n, ev_tick, ev_sp, last_rx, wdt):
    for i in range(lo, hi):
        _advance_one(i, X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P2, G, status,
                     counts, work, log_x, log_cmd, do_log, radio, ev_n, ev_tick, ev_sp,
                     last_rx, wdt)


@leaf
def _reset_rows(idx, pos, yaw, set_yaw, hover, hover_sp, tick, X, fw, sp, status, counts, work,
                phase, G, P2):
    """Vehicles ``idx`` to hover at rest at ``pos`` (``yaw`` if ``set_yaw``), as
    :meth:`Simulator.reset` leaves every vehicle; their tick count restarts at 0.
    ``hover``: the motors' PWM (Eq. 2.11), ``hover_sp``: the setpoint's thrust field at
    hover."""
    for j in range(idx.shape[0]):
        i = idx[j]
        for c in range(X.shape[1]):
            X[i, c] = hover if c >= dyn.N_STATE else 0.0
        for c in range(3):
            X[i, c] = pos[j, c]
        if set_yaw:
            X[i, PSI] = yaw[j]
        fwm.reset_row(X[i], fw[i], hover, hover_sp, G, P2[i])
        for c in range(sp.shape[1]):
            sp[i, c] = 0.0
        sp[i, 3] = hover_sp
        status[i] = 0
        counts[i, 0] = 0
        counts[i, 1] = 0
        for r in range(work.shape[1]):
            for c in range(work.shape[2]):
                work[i, r, c] = 0.0
        phase[i] = tick


PARALLEL_MIN_BATCH = 8  # below this the thread launch costs more than it saves
SETTLE_S = 3.0  # decision: a perturbed vehicle's hover before its trajectory (Simulator.settle)

_NO_LOG_X = np.zeros((0, 0, dyn.N_INTEGRATED))
_NO_LOG_CMD = np.zeros((0, 0, 4))
_NO_EV_N = np.zeros(0, dtype=np.int64)
_NO_EV_TICK = np.zeros((0, 0), dtype=np.int64)
_NO_EV_SP = np.zeros((0, 0, 4))
_NO_WDT = np.zeros(2, dtype=np.int64)


def advance(X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P, G, status, counts, work,
            log_x=None, log_cmd=None, parallel=None, radio=None):
    """Step all vehicles ``n_ticks`` physics ticks in place (see module doc).

    Arrays: ``X (N, 16)`` state + actual motor PWM, ``fw (N, N_FW)``, ``sp (N, 4)``,
    ``tick0 (N,) int64`` each vehicle's own tick count (its firmware-loop phase),
    ``P`` the packed parameters, ``(N_PARAMS,)`` for all or ``(N, N_PARAMS)`` per
    vehicle, ``status (N,) int8``, ``counts (N, 2) int64`` (attitude, rate updates),
    ``work (N, 6, 16)``; optional ``log_x (n_ticks, N, 16)``, ``log_cmd (n_ticks, N, 4)``.
    ``parallel``: the threaded kernel (``None``: when ``N >= PARALLEL_MIN_BATCH``);
    both give the same bits.  ``radio``: the plant's link, ``(ev_n (N,), ev_tick (N, E),
    ev_sp (N, E, 4), last_rx (N,), wdt (2,))``: vehicle ``i`` takes setpoint
    ``ev_sp[i, e]`` at tick ``ev_tick[i, e]`` of the period (``e < ev_n[i]``), notes the
    tick in ``last_rx`` and levels off / stops past ``wdt`` ticks without one
    (``None``: ``sp`` is in force for the whole period).
    """
    do_log = log_x is not None
    if not do_log:
        log_x, log_cmd = _NO_LOG_X, _NO_LOG_CMD
    if parallel is None:
        parallel = X.shape[0] >= PARALLEL_MIN_BATCH
    if P.ndim == 1:
        P = np.ascontiguousarray(np.broadcast_to(P, (X.shape[0], P.shape[0])))
    kern = row_kernel(_advance_parallel, _advance_rows, parallel, X.shape[0])
    if radio is None:
        kern(X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P, G, status, counts, work,
             log_x, log_cmd, do_log, False, _NO_EV_N, _NO_EV_TICK, _NO_EV_SP, _NO_EV_N,
             _NO_WDT)
    else:
        kern(X, fw, sp, tick0, n_ticks, dt, att_div, rate_div, P, G, status, counts, work,
             log_x, log_cmd, do_log, True, *radio)


@dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Loop rates and robustness hooks, validated at construction.

    ========================  =====  ==============================================
    params                    -      the flown vehicle's parameters (default the
                                     ``cf21``'s, :data:`CRAZYFLIE`)
    firmware                  -      the attitude stack the vehicles run: a
                                     :class:`~agiletrack.core.presets.FirmwarePreset`
                                     or its name, the vehicle's build of it (default
                                     ``None``: the vehicle's default, ``thesis`` for
                                     the ``cf21``, ``current`` for the brushless)
    physics_hz                Hz     fixed RK4 step rate, a multiple of the
                                     firmware's main loop (``None``, the default:
                                     that rate, 500 Hz, 1000 Hz for ``current``);
                                     pass ``None`` again when replacing ``firmware``
    control_hz                Hz     outer (tracking) loop, VICON rate §3.2.1 (100)
    position_noise_m          m      std of Gaussian noise on observed position (0)
    velocity_noise_m_s        m/s    std of noise on observed velocity (0)
    attitude_noise_rad        rad    std of noise on observed Euler angles (0)
    rate_noise_rad_s          rad/s  std of noise on observed body rates (0)
    latency_steps             1      setpoints reach the vehicle this many control
                                     periods late (0)
    disturbance_force_n       N      constant external force, inertial frame (0)
    plant                     -      how the plant and its sensing differ from the
                                     trackers' model: a
                                     :class:`~agiletrack.core.plant.PlantModel`, a
                                     domain name or a file (default nominal)
    ========================  =====  ==============================================
    """

    physics_hz: int | None = None
    control_hz: int = 100
    params: CrazyflieParams = field(default=CRAZYFLIE)
    firmware: FirmwarePreset | None = None
    position_noise_m: float = 0.0
    velocity_noise_m_s: float = 0.0
    attitude_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    latency_steps: int = 0
    disturbance_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    plant: PlantModel = field(default=NOMINAL)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, PlantModel):
            object.__setattr__(self, "plant", plant_model(self.plant))
        f = np.asarray(self.disturbance_force_n, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ConfigError(f"SimConfig.disturbance_force_n: must be 3 finite numbers, "
                             f"got {self.disturbance_force_n!r}")
        vehicle = self.params.vehicle
        if self.firmware is None:
            object.__setattr__(self, "firmware", default_firmware(vehicle))
        elif not isinstance(self.firmware, FirmwarePreset):
            object.__setattr__(self, "firmware", firmware_preset(self.firmware, vehicle))
        g = self.firmware
        if g.vehicle is not vehicle:
            raise ConfigError(f"SimConfig.firmware: this {g.name.value} preset is the "
                              f"{g.vehicle.value}'s build; the vehicle is {vehicle.value} "
                              f"(core.presets.firmware_preset(name, vehicle))")
        if self.physics_hz is None:
            object.__setattr__(self, "physics_hz", g.main_loop_hz)
        for name in ("physics_hz", "control_hz", "latency_steps"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
                raise ConfigError(f"SimConfig.{name}: must be an integer, got {v!r}")
        if self.physics_hz < g.main_loop_hz or self.physics_hz % g.main_loop_hz:
            loop = "rate loop" if g.main_loop_hz == g.rate_hz else "main loop"
            raise ConfigError(f"SimConfig.physics_hz: must be a multiple of the {loop}'s "
                             f"{g.main_loop_hz} Hz ({g.name.value} firmware), "
                             f"got {self.physics_hz}")
        if self.control_hz <= 0 or self.physics_hz % self.control_hz:
            raise ConfigError(f"SimConfig.control_hz: must divide physics_hz={self.physics_hz}, "
                             f"got {self.control_hz}")
        if self.latency_steps < 0:
            raise ConfigError(f"SimConfig.latency_steps: must be >= 0, got {self.latency_steps}")
        for name in ("position_noise_m", "velocity_noise_m_s", "attitude_noise_rad",
                     "rate_noise_rad_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ConfigError(f"SimConfig.{name}: must be finite and >= 0, got {v}")
        self.plant.check_ticks(self.physics_hz)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def control_dt_s(self) -> float:
        return 1.0 / self.control_hz

    @property
    def ticks_per_control(self) -> int:
        return self.physics_hz // self.control_hz

    @property
    def expected_latency_s(self) -> float:
        """The setpoint latency a tracker may plan for [s]: what the user declares of
        their link (``latency_steps`` periods here; a plant model adds its mean)."""
        return self.latency_steps * self.control_dt_s + self.plant.expected_latency_s

    @property
    def noisy(self) -> bool:
        return (self.position_noise_m > 0 or self.velocity_noise_m_s > 0
                or self.attitude_noise_rad > 0 or self.rate_noise_rad_s > 0)


def loop_dividers(config: SimConfig) -> tuple[int, int]:
    """Physics ticks per attitude update and per rate-loop cycle (``thesis``,
    ``legacy-2015``) or per main-loop tick (``current``)."""
    f = config.firmware
    return config.physics_hz // f.attitude_hz, config.physics_hz // f.main_loop_hz


class Simulator:
    """N Crazyflies with their firmware stacks; one code path for any N >= 1.

    ``step(setpoint)`` advances one control period under the radio setpoint
    ``(N, 4)`` (see :mod:`agiletrack.core.firmware`) and returns the observed state
    ``(N, 12)``.  Noise (if configured) draws from ``numpy.random.Generator``
    seeded by ``seed``; the true state is :attr:`state`.  ``parallel`` picks the
    threaded or the one-thread kernel (``None``: threaded from 8 vehicles); on a
    machine whose cores are busy with other work (a learner between steps) the
    one-thread kernel can be the faster.
    """

    def __init__(self, n: int, config: SimConfig | None = None, *, seed=None,
                 parallel: bool | None = None, plant_draw: PlantDraw | None = None,
                 vehicle_ids=None):
        if not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"Simulator: number of vehicles must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self.config = config if config is not None else SimConfig()
        c = self.config
        self._P = dyn.pack_params(c.params, c.disturbance_force_n)
        self.plant = None  # the plant model's run time, where the plant is not nominal
        if plant_draw is None and not c.plant.nominal:
            plant_draw = c.plant.draw(self.n, seed, vehicle_ids)
        if plant_draw is not None:
            if plant_draw.n != self.n:
                raise ConfigError(f"Simulator: plant_draw is for {plant_draw.n} vehicles, "
                                  f"not {self.n}")
            from agiletrack.core.plant_runtime import PlantRuntime
            self.plant = PlantRuntime(plant_draw, c, seed)
            self._P2 = self.plant.P2
        else:
            self._P2 = np.ascontiguousarray(np.broadcast_to(self._P, (self.n, dyn.N_PARAMS)))
        self._G = fwm.pack_firmware(c.firmware)
        self._att_div, self._rate_div = loop_dividers(c)
        self._X = np.zeros((self.n, dyn.N_INTEGRATED))
        self._fw = np.zeros((self.n, fwm.N_FW))
        self._sp = np.zeros((self.n, fwm.N_SETPOINT))
        self._work = np.zeros((self.n, 6, dyn.N_INTEGRATED))
        self.status = np.zeros(self.n, dtype=np.int8)
        self.counts = np.zeros((self.n, 2), dtype=np.int64)
        self.parallel = parallel
        self.tick = 0
        self._phase = np.zeros(self.n, dtype=np.int64)  # global tick at each vehicle's reset
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._pending: list[np.ndarray] = []
        self.reset()

    # ---------------------------------------------------------------- state
    @property
    def state(self) -> np.ndarray:
        """True state ``(N, 12)`` (a view; do not modify)."""
        return self._X[:, :N_STATE]

    @property
    def motor_pwm(self) -> np.ndarray:
        """Actual (lagged) motor PWM ``(N, 4)``."""
        return self._X[:, MOTOR_PWM]

    @property
    def motor_rpm(self) -> np.ndarray:
        """Each motor's RPM ``(N, 4)`` (Eq. 2.11 at the actual PWM)."""
        p = self.config.params
        return motor_rpm(self.motor_pwm, p.rpm_per_pwm, p.rpm_offset, p.motor_off_pwm)

    @property
    def setpoint(self) -> np.ndarray:
        """Setpoint in force ``(N, 4)``."""
        return self._sp

    @property
    def firmware_state(self) -> np.ndarray:
        """The firmware's PID and filter state ``(N, firmware.N_FW)`` (a view; do not
        modify): what a model that replays the firmware starts from."""
        return self._fw

    @property
    def threaded(self) -> bool:
        """Whether :meth:`step` runs the threaded kernel (``parallel``, or by batch size)."""
        return self.n >= PARALLEL_MIN_BATCH if self.parallel is None else bool(self.parallel)

    @property
    def t_s(self) -> float:
        return self.tick / self.config.physics_hz

    def reset(self, position_m=None, yaw_rad=None) -> np.ndarray:
        """Hover at rest at ``position_m`` ``(N, 3)`` (default (0, 0, 1) m): motors
        at hover PWM, every integrator zero, clock at 0.  Returns the observation."""
        pos = np.zeros((self.n, 3)) if position_m is None else np.asarray(position_m, float)
        if position_m is None:
            pos[:, Z] = 1.0
        if pos.shape != (self.n, 3) or not np.all(np.isfinite(pos)):
            raise ConfigError(f"Simulator.reset: position_m must be finite with shape "
                              f"({self.n}, 3)")
        self.tick = 0
        self._reset(np.arange(self.n), pos, yaw_rad)
        self._pending = [self._sp.copy() for _ in range(self.config.latency_steps)]
        return self.observe()

    def reset_vehicles(self, index, position_m, yaw_rad=None, plant_ids=None) -> None:
        """Reset only the vehicles ``index`` (``(M,)`` ints) to hover at rest at
        ``position_m`` ``(M, 3)``, as :meth:`reset` does, the others flying on.  Each
        reset vehicle's tick count restarts at 0 (same firmware phase as a fresh
        simulator), so it then evolves bit for bit as it would alone.  ``plant_ids``
        (``(M,)`` ints): draw those vehicles' plants anew as these vehicle ids (domain
        randomisation per episode; ignored with a nominal plant)."""
        idx = np.asarray(index, dtype=np.int64).reshape(-1)
        pos = np.asarray(position_m, dtype=float).reshape(idx.shape[0], 3)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise ConfigError(f"Simulator.reset_vehicles: index out of range 0..{self.n - 1}")
        if not np.all(np.isfinite(pos)):
            raise ConfigError("Simulator.reset_vehicles: position_m must be finite")
        if plant_ids is not None and self.plant is not None:
            self.plant.redraw(idx, plant_ids)
        self._reset(idx, pos, yaw_rad)
        for p in self._pending:
            p[idx] = self._sp[idx]

    @property
    def hover_setpoint(self) -> float:
        """The setpoint's thrust field that holds hover under this firmware (the base
        PWM for ``thesis``)."""
        c = self.config
        if c.firmware is THESIS:
            return c.params.hover_pwm
        from agiletrack.core.setpoints import thrust_to_setpoint
        return float(thrust_to_setpoint(c.params.weight_n, c.params, c.firmware))

    def _reset(self, idx, pos, yaw_rad) -> None:
        """Vehicles ``idx`` to hover at rest at ``pos``, phase at the present tick."""
        yaw = np.zeros(idx.shape[0]) if yaw_rad is None else np.ascontiguousarray(
            np.broadcast_to(np.asarray(yaw_rad, dtype=float), idx.shape))
        p = self.config.params
        hover = p.hover_pwm
        _reset_rows(idx, np.ascontiguousarray(pos, dtype=float), yaw, yaw_rad is not None,
                    hover, self.hover_setpoint, self.tick, self._X,
                    self._fw, self._sp, self.status, self.counts, self._work, self._phase,
                    self._G, self._P2)
        if self.plant is not None:
            self.plant.reset(idx, self._X[idx, :N_STATE])

    def settle(self, seconds: float = SETTLE_S) -> None:
        """Let every vehicle's firmware settle at its hover, as a real flight's take-off
        and hover do before a trajectory starts: ``seconds`` of the level hover setpoint
        with the position and velocity held (the attitude, rates, motors and every
        integrator free: on a perturbed plant the attitude integrators take up its
        static torques), then the vehicles at rest where they were, attitude, motors
        and firmware state kept.  The clock runs on."""
        pos = self._X[:, POS].copy()
        sp = np.tile([0.0, 0.0, 0.0, self.hover_setpoint], (self.n, 1))
        for _ in range(round(seconds * self.config.control_hz)):
            self.step(sp)
            self._X[:, POS] = pos
            self._X[:, VEL] = 0.0
        self._X[:, RATES] = 0.0

    def set_state(self, state: np.ndarray) -> None:
        """Overwrite the rigid-body state ``(N, 12)`` (tests, scenarios)."""
        state = np.asarray(state, float)
        if state.shape != (self.n, N_STATE):
            raise ConfigError(f"Simulator.set_state: expected shape ({self.n}, 12), "
                              f"got {state.shape}")
        self._X[:, :N_STATE] = state

    def snapshot(self) -> dict:
        """Every array the simulation continues from (for checkpoints; the noise
        generator excepted): a dict of copies, see :meth:`restore`."""
        snap = {"X": self._X.copy(), "fw": self._fw.copy(), "sp": self._sp.copy(),
                "status": self.status.copy(), "counts": self.counts.copy(),
                "phase": self._phase.copy(), "tick": np.int64(self.tick),
                "pending": np.array(self._pending).reshape(len(self._pending), self.n, 4)}
        if self.plant is not None:
            snap.update({f"plant_{k}": v for k, v in self.plant.snapshot().items()})
        return snap

    def restore(self, snap: dict) -> None:
        """Continue exactly from a :meth:`snapshot` of a simulator of the same size."""
        if snap["X"].shape != self._X.shape:
            raise ConfigError(f"Simulator.restore: snapshot is for {snap['X'].shape[0]} "
                             f"vehicles, this simulator has {self.n}")
        self._X[:] = snap["X"]
        self._fw[:] = snap["fw"]
        self._sp[:] = snap["sp"]
        self.status[:] = snap["status"]
        self.counts[:] = snap["counts"]
        self._phase[:] = snap["phase"]
        self.tick = int(snap["tick"])
        self._pending = [p.copy() for p in snap["pending"]]
        if self.plant is not None:
            self.plant.restore({k[6:]: v for k, v in snap.items() if k.startswith("plant_")})

    def observe(self) -> np.ndarray:
        """What the tracking controller sees: the state plus configured noise."""
        obs = self.state.copy()
        c = self.config
        if c.noisy:
            r = self._rng
            obs[:, POS] += c.position_noise_m * r.standard_normal((self.n, 3))
            obs[:, VEL] += c.velocity_noise_m_s * r.standard_normal((self.n, 3))
            obs[:, ATT] += c.attitude_noise_rad * r.standard_normal((self.n, 3))
            obs[:, RATES] += c.rate_noise_rad_s * r.standard_normal((self.n, 3))
        if self.plant is not None:
            self.plant.sense(obs, (self.tick - self._phase) // c.ticks_per_control,
                             self.threaded)
        return obs

    # ---------------------------------------------------------------- stepping
    def step(self, setpoint: np.ndarray, *, log: bool = False):
        """Advance one control period under ``setpoint`` ``(N, 4)``.

        Returns the observation ``(N, 12)``; with ``log=True`` returns
        ``(observation, log_x (ticks, N, 16), log_cmd (ticks, N, 4))`` holding
        every physics tick's state, actual motor PWM and setpoint in force.
        """
        sp = np.asarray(setpoint, dtype=float)
        if sp.shape != (self.n, fwm.N_SETPOINT):
            raise ConfigError(f"Simulator.step: setpoint must have shape ({self.n}, 4), "
                              f"got {sp.shape}")
        if self._pending:
            self._pending.append(sp.copy())
            sp = self._pending.pop(0)
        n_ticks = self.config.ticks_per_control
        radio = None
        if self.plant is not None:
            local = self.tick - self._phase
            radio = self.plant.before_period(sp, local, local // n_ticks, self.threaded)
        if radio is None:
            self._sp[:] = sp
        log_x = log_cmd = None
        if log:
            log_x = np.empty((n_ticks, self.n, dyn.N_INTEGRATED))
            log_cmd = np.empty((n_ticks, self.n, fwm.N_SETPOINT))
        advance(self._X, self._fw, self._sp, self.tick - self._phase, n_ticks, self.config.dt_s,
                self._att_div, self._rate_div, self._P2, self._G, self.status, self.counts,
                self._work, log_x, log_cmd, self.threaded, radio)
        self.tick += n_ticks
        obs = self.observe()
        return (obs, log_x, log_cmd) if log else obs
