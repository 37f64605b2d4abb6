"""The interactive 3-D replay: one self-contained HTML file (plotly, its JavaScript
embedded; no server, no network) with the reference and flown paths in 3-D, the
flight box, obstacles and marks, a time slider that moves every vehicle, and the
x / y / z position errors against time with the slider's time marked.

The scene is data (:class:`ReplayScene`); the commands build it from what they flew
(:func:`scene_from_recordings` for ``track``, ``compare`` and ``fly``,
:func:`scene_from_swarm`, :func:`scene_from_avoid`) and :func:`write_replay_html`
draws it.  plotly is the ``replay`` extra, imported only here and only when a replay
is written (:func:`require_plotly`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agiletrack.core._io import atomic_path
from agiletrack.core.arena import THESIS_BOX_M
from agiletrack.core.errors import ConfigError, MissingExtraError
from agiletrack.core.state import POS, PSI
from agiletrack.experiments.runner import M_TO_CM

# decision: a slider of 150 positions moves smoothly and keeps a 20 s flight's frames small
REPLAY_FRAMES = 150
# decision: paths are drawn from at most this many samples each (a 100 Hz, 20 s flight is
# 2 000); the file stays a few hundred kB of data beside plotly's ~4.7 MB of JavaScript
REPLAY_MAX_POINTS = 1500
HEADING_LENGTH_M = 0.4  # the heading drawn from each vehicle's marker (body x), in black
# one colour per vehicle or tracker, cycled: matplotlib's default cycle ("tab10"), so a
# vehicle has the colour of the PNG figures
PALETTE = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf")


def require_plotly():
    """``plotly``, or :class:`MissingExtraError` naming the extra to install."""
    try:
        import plotly
    except ImportError as exc:
        raise MissingExtraError("--html needs the 'replay' extra: pip install "
                                f"\"agiletrack[replay]\" ({exc.name} is missing)") from None
    return plotly


@dataclass(frozen=True, kw_only=True)
class ReplayPath:
    """One vehicle's flight.

    ========  ========  ===================================================
    name               the legend's name (a tracker, a vehicle)
    t_s       s         ``(T,)`` sample times, increasing
    flown_m   m         ``(T, 3)`` flown position
    ref_m     m         ``(T, 3)`` reference position (NaN rows: none, as
                        outside a flight's trajectory legs)
    yaw_rad   rad       ``(T,)`` flown yaw (the heading drawn at the slider's
                        time), or ``None``
    ========  ========  ===================================================
    """

    name: str
    t_s: np.ndarray
    flown_m: np.ndarray
    ref_m: np.ndarray
    yaw_rad: np.ndarray | None = None

    def __post_init__(self) -> None:
        for f in ("t_s", "flown_m", "ref_m"):
            object.__setattr__(self, f, np.asarray(getattr(self, f), dtype=np.float64))
        if self.yaw_rad is not None:
            object.__setattr__(self, "yaw_rad", np.asarray(self.yaw_rad, dtype=np.float64))
            if self.yaw_rad.shape != self.t_s.shape:
                raise ConfigError(f"ReplayPath.yaw_rad ({self.name}): must be "
                                  f"{self.t_s.shape}, got {self.yaw_rad.shape}")
        n = self.t_s.shape[0]
        if self.t_s.ndim != 1 or n < 1:
            raise ConfigError(f"ReplayPath.t_s ({self.name}): must be (T,) with T >= 1, got "
                              f"shape {self.t_s.shape}")
        for f in ("flown_m", "ref_m"):
            if getattr(self, f).shape != (n, 3):
                raise ConfigError(f"ReplayPath.{f} ({self.name}): must be ({n}, 3), got "
                                  f"{getattr(self, f).shape}")
        if n > 1 and not np.all(np.diff(self.t_s) > 0):
            raise ConfigError(f"ReplayPath.t_s ({self.name}): must increase")

    @property
    def error_cm(self) -> np.ndarray:
        """``(T, 3)`` flown - reference [cm] (NaN where there is no reference)."""
        return M_TO_CM * (self.flown_m - self.ref_m)


@dataclass(frozen=True, kw_only=True)
class ReplayScene:
    """What a replay shows.

    =================  ======  ==============================================
    title                      the page's title
    paths                      :class:`ReplayPath` s, one per vehicle or tracker
    box_m              m       ``(2, 3)`` the flight box, lower and upper corner
    obstacles_xy_m     m       ``(K, 2)`` vertical cylinders' centres (floor to
                               the box's top)
    obstacle_radius_m  m       their radius
    obstacle_seen              ``(K,)`` which the sensor saw (drawn darker)
    marks              m       ``((label, (x, y, z)), ...)`` points to mark
    rings              m       ``((label, (x, y, z), radius), ...)`` level circles
    =================  ======  ==============================================
    """

    title: str
    paths: tuple
    box_m: np.ndarray = dataclasses.field(default_factory=lambda: THESIS_BOX_M)
    obstacles_xy_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 2)))
    obstacle_radius_m: float = 0.0
    obstacle_seen: tuple = ()
    marks: tuple = ()
    rings: tuple = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "paths", tuple(self.paths))
        if not self.paths or not all(isinstance(p, ReplayPath) for p in self.paths):
            raise ConfigError("ReplayScene.paths: must be one or more ReplayPath")
        box = np.asarray(self.box_m, dtype=np.float64)
        if box.shape != (2, 3) or not np.all(box[1] > box[0]):
            raise ConfigError(f"ReplayScene.box_m: must be (2, 3), lower below upper, got "
                              f"{box.tolist()}")
        obs = np.asarray(self.obstacles_xy_m, dtype=np.float64).reshape(-1, 2)
        seen = tuple(bool(s) for s in self.obstacle_seen) or (True,) * obs.shape[0]
        if len(seen) != obs.shape[0]:
            raise ConfigError(f"ReplayScene.obstacle_seen: {len(seen)} flags for "
                              f"{obs.shape[0]} obstacles")
        if obs.shape[0] and not self.obstacle_radius_m > 0:
            raise ConfigError(f"ReplayScene.obstacle_radius_m: must be > 0 m, got "
                              f"{self.obstacle_radius_m}")
        object.__setattr__(self, "box_m", box)
        object.__setattr__(self, "obstacles_xy_m", obs)
        object.__setattr__(self, "obstacle_seen", seen)

    @property
    def span_s(self) -> tuple[float, float]:
        """The first and last sample time over every path."""
        return (min(float(p.t_s[0]) for p in self.paths),
                max(float(p.t_s[-1]) for p in self.paths))


def scene_from_recordings(recordings: dict, title: str, vehicle: int = 0,
                          span_s: float | None = None) -> ReplayScene:
    """A scene of ``recordings`` (name -> a recording: ``t_s`` ``(T,)``, ``state``
    ``(T, N, 12)``, ``ref_pos_m`` ``(T, N, 3)``), one path per name, each ``vehicle``'s
    flight up to ``span_s`` (the trajectory's end; a batch hovers on past it)."""
    paths = []
    for name, rec in recordings.items():
        keep = slice(None) if span_s is None else rec["t_s"] <= span_s + 1e-9
        paths.append(ReplayPath(name=name, t_s=rec["t_s"][keep],
                                flown_m=rec["state"][keep, vehicle][:, POS],
                                yaw_rad=rec["state"][keep, vehicle][:, PSI],
                                ref_m=rec["ref_pos_m"][keep, vehicle]))
    return ReplayScene(title=title, paths=tuple(paths))


def scene_from_swarm(report: dict) -> ReplayScene:
    """A scene of a swarm pass (:func:`agiletrack.experiments.swarm.fly`'s report with
    its recording): every vehicle, the meeting point and its circle."""
    rec = report["recording"]
    n = rec["state"].shape[1]
    m = tuple(float(v) for v in report["meeting_point_m"])
    paths = tuple(ReplayPath(name=f"vehicle {i}", t_s=rec["t_s"],
                             flown_m=rec["state"][:, i][:, POS], ref_m=rec["ref_pos_m"][:, i],
                             yaw_rad=rec["state"][:, i][:, PSI])
                  for i in range(n))
    r = float(report["circle_radius_m"])
    return ReplayScene(
        title=f"{report['controller']}: {n} vehicles through the {M_TO_CM * r:.0f} cm circle",
        paths=paths, marks=(("meeting point", m),),
        rings=((f"{M_TO_CM * r:.0f} cm circle", m, r),))


def _trial_name(trial: dict) -> str:
    return trial["name"] if "name" in trial else f"seed {trial['seed']}"


def scene_from_avoid(trial: dict, controller: str = "") -> ReplayScene:
    """A scene of one avoidance trial (:func:`agiletrack.experiments.avoid.run_trial`
    with its recording): the flight against its re-planned reference, the obstacles
    (those the sensor saw darker) and the closest approach."""
    rec = trial["recording"]
    obs = rec["obstacles"]
    known = set(rec["known"])
    flown = rec["state"][:, POS]
    marks = []
    if obs.centers_m.size:
        k, clear = rec["closest_step"], trial["min_clearance_m"]
        label = (f"collision ({M_TO_CM * clear:.1f} cm)" if clear < 0 else
                 f"closest approach ({M_TO_CM * clear:.1f} cm clear)")
        marks.append((label, tuple(float(v) for v in flown[k])))
    outcome = ("success" if trial["success"] else "collided" if trial["collided"] else
               "crashed" if trial["crashed"] else "missed the goal")
    who = f"{controller}, " if controller else ""
    return ReplayScene(
        title=f"avoid: {who}{_trial_name(trial)}, {outcome}",
        paths=(ReplayPath(name=controller or "flown", t_s=rec["t_s"], flown_m=flown,
                          yaw_rad=rec["state"][:, PSI],
                          ref_m=rec["ref_m"][:, :3]),),
        obstacles_xy_m=obs.centers_m, obstacle_radius_m=float(obs.radius_m),
        obstacle_seen=tuple(i in known for i in range(obs.centers_m.shape[0])),
        marks=tuple(marks))


def _thin(n: int, most: int) -> np.ndarray:
    """Indices of at most ``most`` of ``n`` samples, evenly spaced, the last included."""
    if n <= most:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, most).round().astype(np.int64))


def _box_edges(box: np.ndarray) -> tuple[list, list, list]:
    """The 12 edges of ``box`` as one polyline with ``None`` breaks."""
    (x0, y0, z0), (x1, y1, z1) = box
    corners = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
    xs, ys, zs = [], [], []
    for i, a in enumerate(corners):
        for b in corners[i + 1:]:
            if sum(u != v for u, v in zip(a, b, strict=True)) == 1:  # one coordinate apart
                for p in (a, b, (None, None, None)):
                    xs.append(p[0])
                    ys.append(p[1])
                    zs.append(p[2])
    return xs, ys, zs


CYLINDER_SIDES = 24  # an obstacle's cross-section in the replay


def _cylinders(centres: np.ndarray, radius: float, z0: float, z1: float) -> dict:
    """One mesh of vertical cylinders (sides only): vertices and triangles."""
    a = np.linspace(0.0, 2.0 * np.pi, CYLINDER_SIDES, endpoint=False)
    xs, ys, zs, i, j, k = [], [], [], [], [], []
    for c, (cx, cy) in enumerate(centres):
        base = 2 * CYLINDER_SIDES * c
        xs += list(np.tile(cx + radius * np.cos(a), 2))
        ys += list(np.tile(cy + radius * np.sin(a), 2))
        zs += [z0] * CYLINDER_SIDES + [z1] * CYLINDER_SIDES
        for s in range(CYLINDER_SIDES):
            t = (s + 1) % CYLINDER_SIDES
            lo, lo2, hi, hi2 = base + s, base + t, base + CYLINDER_SIDES + s, \
                base + CYLINDER_SIDES + t
            i += [lo, lo2]
            j += [lo2, hi2]
            k += [hi, hi]
    return {"x": xs, "y": ys, "z": zs, "i": i, "j": j, "k": k}


def _nan_to_none(a: np.ndarray) -> list:
    return [None if not np.isfinite(v) else float(v) for v in a]


def replay_figure(scene: ReplayScene, frames: int = REPLAY_FRAMES,
                  max_points: int = REPLAY_MAX_POINTS):
    """The plotly figure of ``scene`` (what :func:`write_replay_html` writes)."""
    require_plotly()
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    if not (isinstance(frames, int) and frames >= 2):
        raise ConfigError(f"replay frames: must be an integer >= 2, got {frames!r}")
    fig = make_subplots(
        rows=3, cols=2, column_widths=[0.58, 0.42], horizontal_spacing=0.06,
        vertical_spacing=0.07, shared_xaxes=True,
        specs=[[{"type": "scene", "rowspan": 3}, {"type": "xy"}], [None, {"type": "xy"}],
               [None, {"type": "xy"}]],
        subplot_titles=("", "x error: flown - reference [cm]",
                        "y error: flown - reference [cm]", "z error: flown - reference [cm]"))
    box = scene.box_m
    xs, ys, zs = _box_edges(box)
    fig.add_trace(go.Scatter3d(x=xs, y=ys, z=zs, mode="lines", name="flight box",
                               line={"color": "#999999", "width": 2}, hoverinfo="skip"),
                  row=1, col=1)
    for seen in (True, False):
        pick = [c for c, s in zip(scene.obstacles_xy_m, scene.obstacle_seen, strict=True)
                if s is seen]
        if pick:
            fig.add_trace(go.Mesh3d(**_cylinders(np.array(pick), scene.obstacle_radius_m,
                                                 box[0, 2], box[1, 2]),
                                    color="#d62728", opacity=0.55 if seen else 0.2,
                                    name="obstacle, seen" if seen else "obstacle, never seen",
                                    showlegend=True, hoverinfo="name"), row=1, col=1)
    for label, (cx, cy, cz), r in scene.rings:
        a = np.linspace(0.0, 2.0 * np.pi, 73)
        fig.add_trace(go.Scatter3d(x=cx + r * np.cos(a), y=cy + r * np.sin(a),
                                   z=np.full(a.shape, cz), mode="lines", name=label,
                                   line={"color": "black", "width": 4}), row=1, col=1)
    for label, (px, py, pz) in scene.marks:
        fig.add_trace(go.Scatter3d(x=[px], y=[py], z=[pz], mode="markers", name=label,
                                   marker={"color": "black", "size": 6, "symbol": "x"}),
                      row=1, col=1)
    lo, hi = box[0].copy(), box[1].copy()
    first = scene.paths[0]
    shared = all(p.t_s.shape == first.t_s.shape and np.array_equal(p.ref_m, first.ref_m,
                                                                  equal_nan=True)
                 for p in scene.paths)  # trackers on one trajectory: one reference line
    for n, p in enumerate(scene.paths):
        color = PALETTE[n % len(PALETTE)]
        keep = _thin(p.t_s.shape[0], max_points)
        t, f, r, e = p.t_s[keep], p.flown_m[keep], p.ref_m[keep], p.error_cm[keep]
        lo = np.fmin(lo, np.nanmin(np.vstack([f, r]), axis=0))
        hi = np.fmax(hi, np.nanmax(np.vstack([f, r]), axis=0))
        if not shared or n == 0:
            fig.add_trace(go.Scatter3d(
                x=_nan_to_none(r[:, 0]), y=_nan_to_none(r[:, 1]), z=_nan_to_none(r[:, 2]),
                mode="lines", name="reference" if shared else f"{p.name}: reference",
                legendgroup=None if shared else p.name,
                line={"color": "black" if shared else color, "width": 3, "dash": "dash"}),
                row=1, col=1)
        fig.add_trace(go.Scatter3d(x=f[:, 0], y=f[:, 1], z=f[:, 2], mode="lines",
                                   name=f"{p.name}: flown", legendgroup=p.name,
                                   line={"color": color, "width": 5}), row=1, col=1)
        for axis in range(3):
            fig.add_trace(go.Scatter(x=t, y=_nan_to_none(e[:, axis]), mode="lines",
                                     name=f"{p.name}: {'xyz'[axis]} error",
                                     legendgroup=p.name, showlegend=False,
                                     line={"color": color, "width": 1.5}),
                          row=axis + 1, col=2)
    t0, t1 = scene.span_s
    times = np.linspace(t0, t1, frames)
    first_marker = len(fig.data)
    for n, p in enumerate(scene.paths):
        x = p.flown_m[0]
        fig.add_trace(go.Scatter3d(x=[x[0]], y=[x[1]], z=[x[2]], mode="markers",
                                   name=f"{p.name} at t", legendgroup=p.name,
                                   showlegend=False,
                                   marker={"color": PALETTE[n % len(PALETTE)], "size": 7}),
                      row=1, col=1)
    for p in scene.paths:  # each vehicle's heading, where the yaw is known
        if p.yaw_rad is not None:
            x, y = p.flown_m[0], p.yaw_rad[0]
            h = x + HEADING_LENGTH_M * np.array([np.cos(y), np.sin(y), 0.0])
            fig.add_trace(go.Scatter3d(x=[x[0], h[0]], y=[x[1], h[1]], z=[x[2], h[2]],
                                       mode="lines", name=f"{p.name} heading",
                                       legendgroup=p.name, showlegend=False,
                                       line={"color": "black", "width": 7}),
                          row=1, col=1)
    markers = list(range(first_marker, len(fig.data)))

    def cursor(t):
        return [{"type": "line", "xref": f"x{a or ''}", "yref": f"y{a or ''} domain",
                 "x0": t, "x1": t, "y0": 0, "y1": 1,
                 "line": {"color": "black", "width": 1, "dash": "dot"}}
                for a in ("", 2, 3)]

    anim = []
    for k, t in enumerate(times):
        data, headings = [], []
        for p in scene.paths:
            j = min(int(np.searchsorted(p.t_s, t)), p.t_s.shape[0] - 1)
            x = p.flown_m[j]
            data.append(go.Scatter3d(x=[x[0]], y=[x[1]], z=[x[2]]))
            if p.yaw_rad is not None:
                h = x + HEADING_LENGTH_M * np.array([np.cos(p.yaw_rad[j]), np.sin(p.yaw_rad[j]),
                                                     0.0])
                headings.append(go.Scatter3d(x=[x[0], h[0]], y=[x[1], h[1]], z=[x[2], h[2]]))
        data += headings
        anim.append(go.Frame(name=str(k), data=data, traces=markers,
                             layout={"shapes": cursor(float(t))}))
    fig.frames = anim
    step_ms = max(1, round(1000.0 * (t1 - t0) / (frames - 1)))  # real time
    play = {"frame": {"duration": step_ms, "redraw": True}, "transition": {"duration": 0},
            "fromcurrent": True, "mode": "immediate"}
    fig.update_layout(
        title={"text": scene.title, "x": 0.01},
        height=760, margin={"l": 10, "r": 10, "t": 60, "b": 10},
        legend={"x": 0.0, "y": 0.98, "bgcolor": "rgba(255,255,255,0.7)"},
        shapes=cursor(t0),
        scene={"xaxis": {"title": {"text": "x [m]"}, "range": [lo[0] - 0.1, hi[0] + 0.1]},
               "yaxis": {"title": {"text": "y [m]"}, "range": [lo[1] - 0.1, hi[1] + 0.1]},
               "zaxis": {"title": {"text": "z [m]"}, "range": [lo[2] - 0.05, hi[2] + 0.1]},
               "aspectmode": "manual",
               "aspectratio": dict(zip("xyz", (hi - lo + [0.2, 0.2, 0.15]) /
                                       float(np.max(hi - lo + [0.2, 0.2, 0.15])),
                                       strict=True))},
        updatemenus=[{"type": "buttons", "direction": "left", "x": 0.0, "y": -0.02,
                      "xanchor": "left", "yanchor": "top", "showactive": False,
                      "buttons": [
                          {"label": "play", "method": "animate", "args": [None, play]},
                          {"label": "pause", "method": "animate",
                           "args": [[None], {"frame": {"duration": 0, "redraw": False},
                                             "mode": "immediate"}]}]}],
        sliders=[{"x": 0.1, "len": 0.48, "y": -0.02, "yanchor": "top",
                  "currentvalue": {"prefix": "t = ", "suffix": " s"},
                  "steps": [{"label": f"{t:.2f}", "method": "animate",
                             "args": [[str(k)], {"frame": {"duration": 0, "redraw": True},
                                                 "transition": {"duration": 0},
                                                 "mode": "immediate"}]}
                            for k, t in enumerate(times)]}])
    fig.update_xaxes(title_text="t [s]", row=3, col=2)
    return fig


def write_replay_html(scene: ReplayScene, path, frames: int = REPLAY_FRAMES,
                      max_points: int = REPLAY_MAX_POINTS) -> None:
    """Write ``scene``'s replay to ``path``: one HTML file, plotly's JavaScript embedded
    (it opens from disk with no network), written whole or not at all."""
    import html

    fig = replay_figure(scene, frames, max_points)
    page = fig.to_html(include_plotlyjs=True, full_html=True, auto_play=False,
                       config={"displaylogo": False, "responsive": True})
    page = page.replace("<head>", f"<head>\n    <title>{html.escape(scene.title)}</title>", 1)
    with atomic_path(path, ".html") as tmp:
        tmp.write_text(page, encoding="utf-8")
