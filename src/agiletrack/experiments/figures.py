"""Figures (matplotlib, imported lazily; the library itself never plots)."""

from __future__ import annotations

import numpy as np

from agiletrack.core._io import atomic_path
from agiletrack.core.state import POS, VEL, VX, VY, X, Y, Z
from agiletrack.experiments.runner import M_TO_CM


def _plt():
    try:
        import matplotlib
    except ImportError as e:  # pragma: no cover - matplotlib is a core dependency
        raise RuntimeError("figures need matplotlib: pip install matplotlib") from e
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path) -> None:
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    fig.clf()


def trajectory_figure(traj, params, path, dt_s: float = 0.01, waypoints_m=None,
                      title: str | None = None) -> None:
    """Top view of the path (with the file's ``waypoints_m`` ``(T, 3)`` where it had
    them), and speed / horizontal acceleration against the limits; for a yaw spline also
    the heading along the path and a panel of yaw and yaw rate against time."""
    plt = _plt()
    t = np.arange(traj.t_start_s, traj.t_end_s + 0.5 * dt_s, dt_s)
    pos = traj.evaluate(t, 0)
    vel = traj.evaluate(t, 1)
    acc = traj.evaluate(t, 2)
    vh = np.linalg.norm(vel[:, :2], axis=1)
    ah = np.linalg.norm(acc[:, :2], axis=1)
    fig, ax = plt.subplots(1, 4 if traj.turns else 3, figsize=(18.5 if traj.turns else 14, 4.2))
    ax[0].plot(pos[:, 0], pos[:, 1], "b-")
    if traj.turns:  # the heading at a dozen points along the path
        k = np.linspace(0, t.size - 1, YAW_HEADINGS).round().astype(int)
        yaw = traj.yaw(t[k])
        ax[0].quiver(pos[k, 0], pos[k, 1], np.cos(yaw), np.sin(yaw), color="tab:green",
                     angles="xy", scale=YAW_HEADINGS, width=0.006, label="heading (yaw)")
    ax[0].plot(traj.control_points_m[:, 0], traj.control_points_m[:, 1], "k.--", lw=0.6,
               label="control points")
    if waypoints_m is not None:
        w = np.asarray(waypoints_m)
        ax[0].plot(w[:, 0], w[:, 1], "o", mfc="none", mec="tab:orange", ms=8, mew=1.5,
                   label="the file's waypoints")
    ax[0].plot(*pos[0, :2], "ko", ms=6, label="start")
    ax[0].plot(*pos[-1, :2], "ks", ms=6, label="end")
    ax[0].set(xlabel="x [m]", ylabel="y [m]", title="path (top view)", aspect="equal")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].plot(t, vh, label="horizontal speed")
    ax[1].plot(t, vel[:, 2], label="climb rate")
    ax[1].axhline(params.max_forward_speed_m_s, color="r", ls="--", label="max forward speed")
    ax[1].axhline(params.max_climb_rate_m_s, color="m", ls=":", label="max climb rate")
    ax[1].set(xlabel="t [s]", ylabel="[m/s]", title="speed")
    ax[1].legend(fontsize=8)
    ax[2].plot(t, ah, label="horizontal acceleration")
    ax[2].plot(t, params.a_max_m_s2(vh), "r--", label="a_max(v)")
    ax[2].set(xlabel="t [s]", ylabel="[m/s^2]", title="acceleration")
    ax[2].legend(fontsize=8)
    if traj.turns:
        ax[3].plot(t, np.degrees(traj.yaw(t)), "tab:green", label="yaw")
        ax[3].set(xlabel="t [s]", ylabel="yaw [deg]", title="yaw and yaw rate")
        rate = ax[3].twinx()
        rate.plot(t, np.degrees(traj.yaw(t, 1)), "tab:purple", ls="--", label="yaw rate")
        rate.set_ylabel("yaw rate [deg/s]")
        lines = ax[3].get_lines() + rate.get_lines()
        ax[3].legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


YAW_HEADINGS = 12  # trajectory_figure: heading arrows along a yaw spline's path


def _arrows(ax, xy: np.ndarray, color: str, n: int = 6) -> None:
    """Direction arrows at ``n`` points along a path ``(T, 2)``."""
    if xy.shape[0] < 3:
        return
    for k in np.linspace(1, xy.shape[0] - 2, n).astype(int):
        d = xy[k + 1] - xy[k - 1]
        if np.hypot(*d) > 0:
            ax.annotate("", xy=xy[k] + 0.5 * d, xytext=xy[k] - 0.5 * d,
                        arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.2})


def tracking_figure(recordings: dict, path, rms: dict, vehicle: int = 0,
                    title: str | None = None, span_s: float | None = None) -> None:
    """One row per tracker (``recordings``: name -> recording): the x-y path, reference
    and flown, with its start, end and direction; z against time; the position errors
    (x, y, z) and velocity errors (vx, vy) against time, each with its RMS in the legend
    (``rms``: name -> the run's metrics ``rms``, ``x_cm`` .. ``vy_cm_s``).  The error
    panels share one scale down the rows, so trackers compare at a glance; ``title``
    names the trajectory or the run.  ``span_s``: the trajectory's duration, where the
    plot ends (a batch flies on to its longest trajectory's end, hovering)."""
    plt = _plt()
    rows = len(recordings)
    fig, ax = plt.subplots(rows, 4, figsize=(18, 3.6 * rows + 0.6), squeeze=False,
                           gridspec_kw={"width_ratios": [1.0, 1.2, 1.4, 1.4]},
                           layout="constrained")
    data = {}
    for name, rec in recordings.items():
        keep = slice(None) if span_s is None else rec["t_s"] <= span_s + 1e-9
        x = rec["state"][keep, vehicle]
        rp, rv = rec["ref_pos_m"][keep, vehicle], rec["ref_vel_m_s"][keep, vehicle]
        data[name] = (rec["t_s"][keep], x, rp, M_TO_CM * (x[:, POS] - rp),
                      M_TO_CM * (x[:, VEL][:, :2] - rv[:, :2]))
    lim_p = 1.08 * max(float(np.abs(d[3]).max()) for d in data.values()) or 1.0
    lim_v = 1.08 * max(float(np.abs(d[4]).max()) for d in data.values()) or 1.0
    for row, (name, (t, x, rp, ep, ev)) in enumerate(data.items()):
        a = ax[row, 0]
        a.plot(rp[:, 0], rp[:, 1], "b-", lw=1.5, label="reference")
        a.plot(x[:, X], x[:, Y], "r--", lw=1.2, label="flown")
        _arrows(a, rp[:, :2], "b")
        a.plot(*rp[0, :2], "ko", ms=6, label="start")
        a.plot(*rp[-1, :2], "ks", ms=6, label="end")
        a.set(xlabel="x [m]", ylabel="y [m]", title=f"{name}: x-y path")
        a.set_aspect("equal", adjustable="datalim")
        a = ax[row, 1]
        a.plot(t, rp[:, 2], "b-", label="reference")
        a.plot(t, x[:, Z], "r--", label="flown")
        a.set(xlabel="t [s]", ylabel="z [m]", title=f"{name}: altitude")
        a = ax[row, 2]
        for j, axis in enumerate("xyz"):
            a.plot(t, ep[:, j], lw=1, label=f"{axis} (RMS {rms[name][f'{axis}_cm']:.2f} cm)")
        a.set(xlabel="t [s]", ylabel="flown - reference [cm]", ylim=(-lim_p, lim_p),
              title=f"{name}: position error")
        a = ax[row, 3]
        for j, axis in enumerate(("vx", "vy")):
            a.plot(t, ev[:, j], lw=1,
                   label=f"{axis} (RMS {rms[name][f'{axis}_cm_s']:.2f} cm/s)")
        a.set(xlabel="t [s]", ylabel="flown - reference [cm/s]", ylim=(-lim_v, lim_v),
              title=f"{name}: velocity error")
        for a in ax[row]:
            a.legend(fontsize=7.5, loc="best")
            a.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    _save(fig, path)
    plt.close(fig)


def rms_distribution_figure(results: dict, path) -> None:
    """Box plot of per-run 3-D position RMS per controller.  ``results``: name -> BatchResult."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(1.8 + 1.6 * len(results), 4))
    names = list(results)
    ax.boxplot([results[n].pos_rms_cm for n in names], showfliers=True)
    ax.set_xticks(range(1, len(names) + 1), names)
    ax.set_yscale("log")
    ax.set(ylabel="3-D position RMS per run [cm]", title="RMS across runs (log scale)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def cem_tradeoff_figure(rows, path) -> None:
    """Position RMS against solve time, one line per horizon, points by sample count."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for H in sorted({r["horizon_steps"] for r in rows}):
        pts = sorted((r for r in rows if r["horizon_steps"] == H), key=lambda r: r["samples"])
        ax.plot([r["solve_ms_median"] for r in pts], [np.hypot(r["x_cm"], r["y_cm"]) for r in pts],
                "o-", label=f"horizon {H} steps ({H / 100:.1f} s)")
        for r in pts:
            ax.annotate(str(r["samples"]), (r["solve_ms_median"], np.hypot(r["x_cm"], r["y_cm"])),
                        textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.set(xlabel="solve time per control step, one vehicle, one core [ms] (median)",
           ylabel="horizontal position RMS [cm]", title="cem: accuracy against solve time "
           "(labels: samples)")
    ax.set_xscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def swarm_figures(report: dict, top_path, xyz_path) -> None:
    """Thesis Fig. 3.5-3.6: top view of the flown paths with the virtual circle, and
    x/y/z against time per vehicle with the planned meeting times."""
    plt = _plt()
    rec = report["recording"]
    t = rec["t_s"]
    pos = rec["state"][:, :, POS]
    ref = rec["ref_pos_m"]
    m = np.asarray(report["meeting_point_m"])
    n = pos.shape[1]
    fig, ax = plt.subplots(figsize=(9.0, 6), layout="constrained")
    for i in range(n):  # the flown path light and wide, the reference dark and thin on top
        line, = ax.plot(pos[:, i, 0], pos[:, i, 1], "-", lw=3.0, alpha=0.45,
                        label=f"vehicle {i} flown")
        ax.plot(ref[:, i, 0], ref[:, i, 1], "--", color=line.get_color(), lw=1.0, zorder=3)
        ax.plot(pos[0, i, 0], pos[0, i, 1], "o", color=line.get_color())
    ax.plot([], [], "k--", lw=1.0, label="reference (each vehicle's colour)")
    ax.plot([], [], "ko", label="start")
    circ = plt.Circle((m[0], m[1]), report["circle_radius_m"], fill=False, color="k", lw=1.5,
                      label=f"{100 * report['circle_radius_m']:.0f} cm circle")
    ax.add_patch(circ)
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title=f"{report['controller']}: {n} vehicles through the "
           f"{100 * report['circle_radius_m']:.0f} cm circle")
    fig.legend(fontsize=7, loc="outside right upper")  # beside the axes: it hides no path
    _save(fig, top_path)
    plt.close(fig)
    fig, axes = plt.subplots(3, 1, figsize=(10, 8.0), sharex=True)
    for k, name in enumerate("xyz"):
        for i in range(n):
            axes[k].plot(t, pos[:, i, k], lw=1.0, label=f"vehicle {i}" if k == 0 else None)
        axes[k].axhline(m[k], color="k", ls="--", lw=0.8,
                        label="meeting point" if k == 0 else None)
        for j, v in enumerate(report["vehicles"]):
            axes[k].axvline(v["planned_time_s"], color="0.7", lw=0.6,
                            label="planned meeting time" if k == 0 and j == 0 else None)
        axes[k].set_ylabel(f"{name} [m]")
        axes[k].grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    axes[0].set_title(f"{report['controller']}: x, y, z of every vehicle")
    axes[0].legend(fontsize=7, ncol=min(4, n + 2), loc="best")
    fig.tight_layout()
    _save(fig, xyz_path)
    plt.close(fig)


AVOID_CONE_EVERY_S = 0.5  # avoid.png: the sensor's field drawn this often along the flight,
AVOID_CONE_MIN_SPEED_M_S = 0.1  # while the vehicle moves (hovering at the goal, it looks about)


def _closest_approach(trial: dict):
    """``(k, clearance_m)``: the recorded step nearest an obstacle and its clearance, as
    the trial measured them (``None, None`` in an empty field)."""
    if not trial["recording"]["obstacles"].centers_m.size:
        return None, None
    return trial["recording"]["closest_step"], trial["min_clearance_m"]


def avoid_figure(trial: dict, path, config=None) -> None:
    """Thesis Fig. 3.11: initial straight line, re-planned reference, flown path, obstacles
    (seen ones dark), the closest approach (marked as the collision where it was one);
    with ``config`` (the :class:`AvoidConfig` flown) also the sensor's field every
    ``AVOID_CONE_EVERY_S`` (looking at the reference ahead, as the planner's sensor does)."""
    plt = _plt()
    from matplotlib.patches import Wedge
    rec = trial["recording"]
    fig, ax = plt.subplots(figsize=(7, 6.5))
    obs = rec["obstacles"]
    known = set(rec["known"])
    radii = obs.each_radius_m
    for i, c in enumerate(obs.centers_m):
        ax.add_patch(plt.Circle(c, radii[i], color="r", alpha=0.9 if i in known else 0.3,
                                label=None))
    ax.plot([], [], "o", color="r", alpha=0.9, label="obstacle, seen")
    ax.plot([], [], "o", color="r", alpha=0.3, label="obstacle, never seen")
    if config is not None and rec["t_s"].size > 1:
        dt = float(rec["t_s"][1] - rec["t_s"][0])
        every = max(1, round(AVOID_CONE_EVERY_S / dt))
        ahead = max(1, round(config.look_ahead_s / dt))
        pos, ref = rec["state"][:, X:Y + 1], rec["ref_m"][:, 0:2]
        for j, k in enumerate(range(0, pos.shape[0] - 1, every)):
            h = ref[min(k + ahead, ref.shape[0] - 1)] - pos[k]
            speed = float(np.linalg.norm(rec["state"][k, VX:VY + 1]))
            if np.linalg.norm(h) < 1e-3 or speed < AVOID_CONE_MIN_SPEED_M_S:
                continue
            mid = np.degrees(np.arctan2(h[1], h[0]))
            half = config.sensor_fov_deg / 2
            ax.add_patch(Wedge(pos[k], config.sensor_range_m, mid - half, mid + half,
                               color="tab:blue", alpha=0.12, lw=0,
                               label=(f"sensor field ({config.sensor_range_m:g} m, "
                                      f"{config.sensor_fov_deg:g} deg) every "
                                      f"{AVOID_CONE_EVERY_S:g} s") if j == 0 else None))
    k, clear = _closest_approach(trial)
    if k is not None:
        hit = clear < 0
        ax.plot(*rec["state"][k, X:Y + 1], "X" if hit else "D", color="k", ms=10, zorder=6,
                label=(f"collision (clearance {M_TO_CM * clear:.1f} cm)" if hit else
                       f"closest approach ({M_TO_CM * clear:.1f} cm clear)"))
    t0 = np.linspace(rec["initial"].t_start_s, rec["initial"].t_end_s, 400)
    p0 = rec["initial"].evaluate(t0)
    ax.plot(p0[:, 0], p0[:, 1], color="purple", lw=1.0, label="initial straight line")
    ax.plot(rec["ref_m"][:, 0], rec["ref_m"][:, 1], "g-", lw=1.2, label="reference (re-planned)")
    ax.plot(rec["state"][:, X], rec["state"][:, Y], color="orange", lw=1.2, ls="--",
            label="flown")
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title=f"{_trial_name(trial)}: {_outcome(trial)}, "
           f"min clearance {100 * trial['min_clearance_m']:.0f} cm")
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _trial_name(trial: dict) -> str:
    """A trial's name in a title: ``seed S``, or a flight's own (``name``)."""
    return trial["name"] if "name" in trial else f"seed {trial['seed']}"


def _outcome(trial: dict) -> str:
    if trial["success"]:
        return "success"
    return "collided" if trial["collided"] else "crashed" if trial["crashed"] else \
        "missed the goal"


def avoid_trials_figure(trials: list[dict], path, max_panels: int = 30) -> None:
    """Every trial (up to ``max_panels``) in its own panel: its obstacles, reference and
    flown path, the closest approach, its outcome in the title."""
    plt = _plt()
    shown = trials[:max_panels]
    cols = min(5, len(shown))
    rows = -(-len(shown) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.3 * rows), squeeze=False,
                             layout="constrained")
    for a in axes.ravel()[len(shown):]:
        a.set_visible(False)
    for a, trial in zip(axes.ravel(), shown, strict=False):
        rec = trial["recording"]
        obs = rec["obstacles"]
        radii = obs.each_radius_m
        for c, r in zip(obs.centers_m, radii, strict=True):
            a.add_patch(plt.Circle(c, r, color="r", alpha=0.6))
        a.plot(rec["ref_m"][:, 0], rec["ref_m"][:, 1], "-", color="0.45", lw=0.8)
        color = "tab:green" if trial["success"] else "tab:red"
        a.plot(rec["state"][:, X], rec["state"][:, Y], color=color, lw=1.4, ls="--")
        k, clear = _closest_approach(trial)
        if k is not None:
            a.plot(*rec["state"][k, X:Y + 1], "X" if clear < 0 else "D", color="k", ms=6)
        a.set_title(f"seed {trial['seed']}: {_outcome(trial)}", fontsize=9,
                    color="k" if trial["success"] else "tab:red")
        a.set_aspect("equal")
        a.tick_params(labelsize=7)
    more = f" (the first {len(shown)} of {len(trials)})" if len(trials) > len(shown) else ""
    import textwrap  # the title wrapped to the figure's width (two panels are 6.4 in wide)
    fig.suptitle(textwrap.fill(f"every trial{more}: grey reference, dashed flight (green: "
                               "success, red: failed), black: closest approach (X: collision)",
                               width=max(40, 22 * cols)), fontsize=10)
    _save(fig, path)
    plt.close(fig)


def training_curve_figure(curve: list[dict], path, domain: str | None = None,
                          domain_from_steps: int = 0, best_steps: int | None = None) -> None:
    """Validation RMS against training steps and against wall time (``train ppo``);
    ``domain``: the plant domain validation flies (in the title), and where a curriculum
    switched training to it, ``domain_from_steps`` (> 0: a dashed line there).  Every
    validation with crashed or out-of-bounds runs is marked with their count, and
    ``best_steps`` (the kept ``best_policy.npz``) with a star."""
    plt = _plt()
    steps = np.array([r["steps"] for r in curve], dtype=float)
    wall = np.array([r["wall_s"] for r in curve], dtype=float)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.2))
    for key, label in (("x_cm", "x [cm]"), ("y_cm", "y [cm]"), ("vx_cm_s", "vx [cm/s]"),
                       ("vy_cm_s", "vy [cm/s]")):
        v = np.array([r[key] for r in curve], dtype=float)
        ax[0].plot(steps / 1e6, v, ".-", label=label)
        ax[1].plot(wall / 60.0, v, ".-", label=label)
    failed = [(k, r["crashed"] + r["out_of_bounds"]) for k, r in enumerate(curve)
              if r["crashed"] + r["out_of_bounds"] > 0]
    for a, xs in ((ax[0], steps / 1e6), (ax[1], wall / 60.0)):
        for j, (k, count) in enumerate(failed):
            y = curve[k]["x_cm"]
            a.plot(xs[k], y, "x", color="red", ms=8, mew=1.5,
                   label="crashed + out of bounds (count)" if j == 0 else None)
            a.annotate(str(count), (xs[k], y), textcoords="offset points", xytext=(6, -12),
                       fontsize=8, color="red", zorder=6,
                       bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                             "alpha": 0.85})
        best = [k for k, r in enumerate(curve) if r["steps"] == best_steps]
        if best:
            k = best[-1]
            a.plot(xs[k], curve[k]["x_cm"], "*", color="gold", mec="k", ms=14, zorder=5,
                   label=f"best: best_policy.npz ({curve[k]['steps'] / 1e6:.2f} M steps)")
    where = f" ({domain} plant)" if domain else ""
    ax[0].set(xlabel="training steps [millions]", ylabel="validation RMS (mean over runs)",
              yscale="log", title=f"validation RMS{where} against steps")
    ax[1].set(xlabel="wall time [min]", yscale="log", title="against wall time")
    if domain_from_steps > 0 and domain_from_steps <= steps[-1]:
        ax[0].axvline(domain_from_steps / 1e6, color="0.4", ls="--", lw=1.0,
                      label=f"training on {domain or 'the domain'} from here")
    for a in ax:
        a.grid(True, which="both", lw=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


STEP_LEVELS = (0.63, 0.90)  # the fractions of the step whose crossing times are reported
_STEP_QUANTITY = {"roll": "roll angle", "pitch": "pitch angle",
                  "yawrate": "yaw rate (clockwise positive, as sent)"}


def step_response_figure(responses: dict, path, highlight: str | None = None,
                         what: str = "the firmware presets' responses") -> None:
    """The step responses of several firmware presets to the same step, on one axes
    (``agiletrack firmware step``).  ``responses``: preset name ->
    :class:`~agiletrack.core.response.StepResponse` (one axis and amplitude); the
    held setpoint dashed, the 63 % and 90 % levels dotted, each response's crossings
    of them marked; ``highlight`` (a name of ``responses``) drawn bold, its crossing
    times dropped to the time axis; ``what`` ends the title."""
    plt = _plt()
    first = next(iter(responses.values()))
    amp, unit, axis = first.amplitude, first.unit, first.axis.value
    t_end = max(float(r.t_s[-1]) for r in responses.values())
    fig, ax = plt.subplots(figsize=(9, 5.2))
    ax.plot([0.0, 0.0, t_end], [0.0, amp, amp], "k--", lw=1.0,
            label=f"setpoint: {amp:g} {unit} from t = 0")
    for frac in STEP_LEVELS:
        ax.axhline(frac * amp, color="0.45", ls=":", lw=0.9)
        ax.annotate(f"{100 * frac:.0f} % of the step", (t_end, frac * amp),
                    xytext=(-4, -3 if amp > 0 else 3), textcoords="offset points",
                    ha="right", va="top" if amp > 0 else "bottom", fontsize=8, color="0.3")
    for i, (name, r) in enumerate(responses.items()):
        m = r.metrics()
        bold = name == highlight
        times = ", ".join("-" if m[k] is None else f"{1000 * m[k]:.0f} ms"
                          for k in ("t63_s", "t90_s"))
        label = (f"{name}{' (requested)' if bold else ''}: t63, t90 {times}; "
                 f"overshoot {m['overshoot_pct']:.1f} %")
        line, = ax.plot(r.t_s, r.value, color=f"C{i}", lw=2.4 if bold else 1.2,
                        alpha=1.0 if bold else 0.8, zorder=3 if bold else 2, label=label)
        for frac, key in zip(STEP_LEVELS, ("t63_s", "t90_s"), strict=True):
            if m[key] is None:
                continue
            ax.plot(m[key], frac * amp, "o", color=line.get_color(), ms=6 if bold else 4,
                    zorder=4)
            if bold:
                ax.plot([m[key], m[key]], [0.0, frac * amp], color=line.get_color(), lw=0.8,
                        ls="-.", zorder=1)
    ax.set(xlim=(-0.02 * t_end, t_end), xlabel="t since the step [s]",
           ylabel=f"{_STEP_QUANTITY.get(axis, axis)} [{unit}]",
           title=f"{axis} step of {amp:g} {unit} from hover: {what}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right" if amp > 0 else "upper right")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
