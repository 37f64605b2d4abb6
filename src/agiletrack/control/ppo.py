"""``ppo``: the deep-RL tracker of thesis §4, run in plain numpy.

The policy is an MLP trained by PPO (:mod:`agiletrack.learning.train`, torch needed only
there) and stored as ``.npz`` (arrays and a JSON manifest; loaded with
``allow_pickle=False``, so a policy file cannot run code).  At each control step
the observation of :func:`agiletrack.control.observation.observe_table` (the same code the training
environment runs) goes through the network's deterministic mean action,
clipped to ``[-1, 1]`` and scaled to ``[phi_cmd, theta_cmd]``; altitude by the
altitude PID, as in training.

Decision: the ``ppo`` tracker passes the policy's command through the wall shield
(:mod:`agiletrack.control.shield`, default :class:`WallShieldConfig`) before
it is sent; the policy's own observation then carries the commands actually sent.
``ppo-raw`` (``shield=None``) is the policy alone, which is what training
validates.  Far from the walls the two are bit-for-bit the same.

Policy file keys: ``manifest`` (JSON text: ``format``, ``observation``,
``activation``, ``action_scale_deg``, ``n_layers``, training figures), and
``w0, b0, ..., w{L-1}, b{L-1}``: layer ``j`` maps ``x -> x @ w_j.T + b_j``,
``tanh`` between layers, none after the last (2 outputs).  Each layer is one
compiled loop that sums every output in the same order whatever the batch (a
BLAS product changes its order with the batch size): a batch flies each
vehicle's bits exactly as that vehicle alone.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

import numpy as np

from agiletrack.control.base import Controller, Reference, yaw_hold
from agiletrack.control.observation import (
    OBS_SIZE,
    ObservationMode,
    episode_table,
    lookahead_steps,
    observe_table,
)
from agiletrack.control.shield import WallShield, WallShieldConfig
from agiletrack.core._jit import leaf
from agiletrack.core.errors import ConfigError
from agiletrack.core.setpoints import AltitudeHold, from_attitude_altitude, from_thrust_attitude
from agiletrack.core.sim import SimConfig
from agiletrack.core.state import PSI

POLICY_FORMAT = "agiletrack.ppo-policy/1"
# thesis preset, trained by the default command: under the realistic domain after a nominal
# curriculum, with observation noise and latency in the loop (docs/ppo.md#robustness)
SHIPPED_POLICY = "ppo_tracking.npz"
NOMINAL_POLICY = "ppo_tracking_nominal.npz"  # thesis preset, trained on the nominal plant
# the shipped policy of each firmware preset (each trained on its preset, ``train
# --firmware``; docs/ppo.md): ``ppo`` flies SHIPPED_POLICIES, ``ppo-nominal`` the policies
# trained on the nominal plant (legacy-2015 has only that one). current's ``ppo`` trained
# under the realistic domain from the first step (``train ppo --firmware current
# --nominal-steps 0``): its nominal policy crashes 404 of 500 runs under the domain
# (docs/ppo.md#a-policy-per-firmware-preset)
SHIPPED_POLICIES = {"thesis": SHIPPED_POLICY, "legacy-2015": "ppo_tracking_legacy-2015.npz",
                    "current": "ppo_tracking_current_realistic.npz"}
NOMINAL_POLICIES = {**SHIPPED_POLICIES, "thesis": NOMINAL_POLICY,
                    "current": "ppo_tracking_current.npz"}
# another vehicle's policies by (vehicle, firmware): ppo and ppo-nominal fly the same one,
# trained by ``agiletrack train ppo --vehicle cf21-brushless`` (docs/vehicles.md)
VEHICLE_POLICIES = {("cf21-brushless", "current"): "ppo_tracking_cf21-brushless.npz"}
DEFAULT_SHIELD = WallShieldConfig()
ACTIVATIONS = ("tanh",)
# Bounds a policy file is checked against at load (decision: far above any trained policy's,
# far below what would overflow or stall a control step; docs/ppo.md#policy-files).  The
# shipped policies: |weight| < 0.9, 64-wide layers, 3 layers, ~55 kB.  With |w| <= 1e3 and
# widths <= 512 every pre-activation of a finite observation is finite (tanh bounds the
# hidden ones to 1), so a checked policy cannot make NaN from finite inputs; the largest
# admitted network costs ~2 M multiply-adds per vehicle and step.
POLICY_MAX_ABS_WEIGHT = 1e3
POLICY_MAX_WIDTH = 512
POLICY_MAX_LAYERS = 8
POLICY_MAX_FILE_BYTES = 32 * 2**20


@leaf
def _dense(x, wt, b, tanh, out):
    """``out = x @ wt + b`` (then ``tanh`` if asked), ``x (N, i)``, ``wt (i, o)`` (the
    layer's weights transposed): each output summed over ``i`` in index order, from
    ``b``, the same for any ``N``.  The outputs of a row accumulate side by side (the
    inner loop runs over them: vector lanes), each in its own order."""
    n_in, n_out = wt.shape
    for n in range(x.shape[0]):
        for o in range(n_out):
            out[n, o] = b[o]
        for k in range(n_in):
            xk = x[n, k]
            for o in range(n_out):
                out[n, o] += xk * wt[k, o]
        if tanh:
            for o in range(n_out):
                out[n, o] = math.tanh(out[n, o])


class PolicyError(ConfigError):
    """A policy file that cannot be used: one line naming the file, field and problem."""

    def __init__(self, source, field: str, problem: str):
        super().__init__(f"{source}: {field}: {problem}")


def shipped_policy_path(firmware: str = "thesis", nominal: bool = False,
                        vehicle: str = "cf21") -> Path:
    """The policy shipped for the firmware preset named ``firmware`` (``nominal``: the
    one trained on the nominal plant, ``ppo-nominal``) of the vehicle ``vehicle``."""
    if vehicle != "cf21":
        if (vehicle, firmware) not in VEHICLE_POLICIES:
            raise ConfigError(f"ppo: no policy is shipped for the {vehicle} on {firmware}; "
                              "train one (agiletrack train ppo --vehicle) and pass --policy")
        name = VEHICLE_POLICIES[vehicle, firmware]
    else:
        name = (NOMINAL_POLICIES if nominal else SHIPPED_POLICIES)[firmware]
    return Path(str(resources.files("agiletrack") / "policies" / name))


class MLPPolicy:
    """Deterministic actor ``(N, d) -> (N, 2)`` in numpy."""

    def __init__(self, weights: list[tuple[np.ndarray, np.ndarray]], manifest: dict):
        self.weights = [(np.ascontiguousarray(w, dtype=np.float64),
                         np.ascontiguousarray(b, dtype=np.float64)) for w, b in weights]
        for j, (w, b) in enumerate(self.weights):  # the compiled layers do not check bounds
            width = self.weights[j - 1][0].shape[0] if j else w.shape[1]
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ConfigError(f"policy: layer {j} has w {w.shape}, b {b.shape}; "
                                 f"it must take {width} inputs")
        self._transposed = [np.ascontiguousarray(w.T) for w, _ in self.weights]  # for _dense
        self.manifest = manifest
        self.observation = ObservationMode(manifest["observation"])
        self.activation = manifest["activation"]
        self.action_scale_deg = float(manifest["action_scale_deg"])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(obs, dtype=np.float64)
        width = self.weights[0][0].shape[1]
        if x.ndim != 2 or x.shape[1] != width:  # the compiled layers do not check bounds
            raise ConfigError(f"policy: observation must be (N, {width}), got {x.shape}")
        last = len(self.weights) - 1
        for j, (w, b) in enumerate(self.weights):
            out = np.empty((x.shape[0], w.shape[0]))
            _dense(x, self._transposed[j], b, j < last, out)
            x = out
        return np.clip(x, -1.0, 1.0)

    def save(self, path) -> None:
        """Write the ``.npz`` atomically (see the module doc for the layout)."""
        from agiletrack.core._io import atomic_path
        arrays = {"manifest": np.array(json.dumps(self.manifest, sort_keys=True))}
        for j, (w, b) in enumerate(self.weights):
            arrays[f"w{j}"] = w
            arrays[f"b{j}"] = b
        with atomic_path(path, ".npz") as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path) -> MLPPolicy:
        """Read and validate a policy file; any problem raises :class:`PolicyError`."""
        src = str(path)
        if not Path(path).is_file():
            raise PolicyError(src, "file", "not found")
        size = Path(path).stat().st_size
        if size > POLICY_MAX_FILE_BYTES:
            raise PolicyError(src, "file", f"{size} bytes, over the {POLICY_MAX_FILE_BYTES} "
                                           "a policy may have")
        try:
            _check_npz_headers(path)  # before any array is read: a small file can inflate
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except PolicyError:
            raise
        except Exception as exc:  # noqa: BLE001  (zip, header or pickle errors alike)
            raise PolicyError(src, "file", f"not a readable .npz policy ({exc})") from None
        if "manifest" not in data:
            raise PolicyError(src, "manifest", "missing")
        try:
            manifest = json.loads(str(data["manifest"]))
        except (ValueError, TypeError):
            raise PolicyError(src, "manifest", "not valid JSON") from None
        if not isinstance(manifest, dict) or manifest.get("format") != POLICY_FORMAT:
            raise PolicyError(src, "manifest.format", f"expected {POLICY_FORMAT!r}")
        obs = manifest.get("observation")
        if obs not in [m.value for m in ObservationMode]:
            raise PolicyError(src, "manifest.observation", f"unknown observation {obs!r}")
        if manifest.get("activation") not in ACTIVATIONS:
            raise PolicyError(src, "manifest.activation",
                              f"unknown activation {manifest.get('activation')!r}")
        scale = manifest.get("action_scale_deg")
        if not isinstance(scale, (int, float)) or not 0 < scale <= 90:
            raise PolicyError(src, "manifest.action_scale_deg",
                              f"must be in (0, 90], got {scale!r}")
        n_layers = manifest.get("n_layers")
        if not isinstance(n_layers, int) or not 1 <= n_layers <= POLICY_MAX_LAYERS:
            raise PolicyError(src, "manifest.n_layers",
                              f"must be an integer in [1, {POLICY_MAX_LAYERS}], got {n_layers!r}")
        weights = []
        width = OBS_SIZE[ObservationMode(obs)]
        for j in range(n_layers):
            for key in (f"w{j}", f"b{j}"):
                if key not in data:
                    raise PolicyError(src, key, "missing")
            w, b = data[f"w{j}"].astype(np.float64), data[f"b{j}"].astype(np.float64)
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise PolicyError(src, f"w{j}", f"shape {w.shape} / b {b.shape} does not take "
                                  f"{width} inputs")
            if w.shape[0] > POLICY_MAX_WIDTH:
                raise PolicyError(src, f"w{j}", f"{w.shape[0]} outputs, over the "
                                                f"{POLICY_MAX_WIDTH} a layer may have")
            for key, arr in ((f"w{j}", w), (f"b{j}", b)):
                if not np.all(np.isfinite(arr)):
                    raise PolicyError(src, key, "not finite")
                if np.max(np.abs(arr), initial=0.0) > POLICY_MAX_ABS_WEIGHT:
                    raise PolicyError(src, key, f"|value| up to {np.max(np.abs(arr)):.3g}, "
                                                f"over the {POLICY_MAX_ABS_WEIGHT:g} allowed")
            weights.append((w, b))
            width = w.shape[0]
        if width != 2:
            raise PolicyError(src, f"w{n_layers - 1}", f"must give 2 actions, gives {width}")
        return cls(weights, manifest)


def _check_npz_headers(path) -> None:
    """Every member of the ``.npz`` at ``path`` is a plain numeric ``.npy`` (or the
    manifest's text) no larger than a policy may be, read from its header alone."""
    import zipfile
    src = str(path)
    total = 0
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            with zf.open(info) as fh:
                version = np.lib.format.read_magic(fh)
                if version not in ((1, 0), (2, 0)):
                    raise PolicyError(src, info.filename.removesuffix(".npy"),
                                      f".npy format {version} (a policy uses 1.0 or 2.0)")
                read = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                        else np.lib.format.read_array_header_2_0)
                shape, _, dtype = read(fh)
            if dtype.hasobject:
                raise PolicyError(src, info.filename.removesuffix(".npy"),
                                  "holds Python objects (a policy holds numbers and text)")
            total += math.prod(shape) * dtype.itemsize
            if total > POLICY_MAX_FILE_BYTES:
                raise PolicyError(src, info.filename.removesuffix(".npy"),
                                  f"arrays of over {POLICY_MAX_FILE_BYTES} bytes")


class PPOController(Controller):
    """Runs an :class:`MLPPolicy` (default: the policy shipped for the firmware preset
    the controller is reset with, each trained on its own preset).

    The observation's reference rows come from the trajectories given at
    :meth:`reset` (the rows each call's ``Reference`` carries), at the step
    ``ref.t_s`` names; the altitude PID reads ``ref`` itself.  ``shield``: a
    :class:`WallShieldConfig` (the default one when left out) or ``None`` for the
    policy's commands unfiltered; the braking tilt is the policy's action scale.

    A step whose action is not finite (a NaN or infinite observation) flies the level
    command with the altitude hold instead, and ``fallback_steps (N,)`` counts those
    steps per vehicle (``track`` reports it)."""

    name = "ppo"

    def __init__(self, policy=None, *, shield: WallShieldConfig | None = DEFAULT_SHIELD,
                 nominal: bool = False):
        self._shipped = policy is None  # pick the preset's policy at reset
        self._nominal = bool(nominal)
        if isinstance(policy, MLPPolicy):
            self.policy = policy
        else:
            self.policy = MLPPolicy.load(policy if policy is not None
                                         else shipped_policy_path(nominal=self._nominal))
        self._policy_key = ("thesis", "cf21")  # (firmware, vehicle) of the shipped one
        self._scale_rad = math.radians(self.policy.action_scale_deg)
        if shield is not None and not isinstance(shield, WallShieldConfig):
            raise TypeError(f"ppo: shield must be a WallShieldConfig or None, got {shield!r}")
        self.shield = (WallShield(shield, model_params=self.model_params)
                       if shield is not None else None)

    def reset(self, n: int, config: SimConfig, trajectories=None) -> None:
        if trajectories is None:
            raise ConfigError("ppo: needs the trajectories at reset (it looks ahead)")
        self._dt = config.control_dt_s
        trajectories = list(trajectories)
        if len(trajectories) != n:
            raise ConfigError(f"ppo: {len(trajectories)} trajectories for {n} vehicles")
        key = (config.firmware.name.value, config.params.vehicle.value)
        if self._shipped and key != self._policy_key:
            self.policy = MLPPolicy.load(shipped_policy_path(key[0], self._nominal, key[1]))
            self._policy_key = key
            self._scale_rad = math.radians(self.policy.action_scale_deg)
        tabs = [episode_table(tr, self._dt) for tr in trajectories]
        t_max = max(t.shape[0] for t in tabs)
        self._table = np.empty((n, t_max, 3, 3))
        for i, t in enumerate(tabs):
            self._table[i, :t.shape[0]] = t
            self._table[i, t.shape[0]:] = t[-1]
        self._hold = AltitudeHold(n, dt_s=self._dt, params=self.model_params,
                                  firmware=config.firmware)
        self._a1 = np.zeros((n, 2))
        self._a2 = np.zeros((n, 2))
        self.fallback_steps = np.zeros(n, dtype=np.int64)
        # level at the model's hover thrust: the fallback where even the hold has no thrust
        self._level_hover = from_thrust_attitude(
            np.full(n, self.model_params.weight_n), np.zeros(n), np.zeros(n), 0.0,
            self.model_params, config.firmware)
        if self.shield is not None:
            self.shield.model_params = self.model_params  # set after construction
            self.shield.reset(n, config.control_hz, self._scale_rad, trajectories,
                              config.firmware)

    def __call__(self, state: np.ndarray, ref: Reference) -> np.ndarray:
        # past a span's end the rows repeat the held end state, so a later k reads
        # the last row whose look-ahead still fits the table
        k_max = self._table.shape[1] - 1 - max(lookahead_steps(self._dt))
        k = np.full(state.shape[0], min(round(ref.t_s / self._dt), k_max), dtype=np.int64)
        obs = observe_table(self.policy.observation, state, self._table, k, self._a1,
                            self._a2, self._dt)
        a = self.policy(obs) * self._scale_rad
        bad = ~np.all(np.isfinite(a), axis=1)
        a[bad] = 0.0
        if self.shield is not None:
            a = self.shield.filter(state, a)
            a[bad] = 0.0
        sp = from_attitude_altitude(a[:, 0], a[:, 1], state, self._hold, ref.pos_m[:, 2],
                                    ref.vel_m_s[:, 2], ref.acc_m_s2[:, 2],
                                    yaw_hold(ref, state[:, PSI]))
        bad |= ~np.all(np.isfinite(sp), axis=1) | ~np.all(np.isfinite(a), axis=1)
        if bad.any():  # a non-finite state or action: level, never NaN to the motors
            a[bad] = 0.0
            # [roll, pitch, yaw rate] level; thrust the hold's where finite, else hover's
            no_thrust = bad & ~np.isfinite(sp[:, 3])
            sp[no_thrust, 3] = self._level_hover[no_thrust, 3]
            sp[bad, :3] = self._level_hover[bad, :3]
            self._hold.integral_m_s[~np.isfinite(self._hold.integral_m_s)] = 0.0
            self.fallback_steps[bad] += 1
        self._a2, self._a1 = self._a1, a
        return sp
