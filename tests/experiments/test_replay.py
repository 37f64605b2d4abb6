"""The interactive 3-D replay (agiletrack.experiments.replay): what the figure holds, the
self-contained file, bad scenes, the missing extra, and the page in a real browser."""

import math
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from agiletrack.core.errors import ConfigError, MissingExtraError

plotly = pytest.importorskip("plotly")

from agiletrack.experiments import replay
from agiletrack.experiments.replay import ReplayPath, ReplayScene


def _path(name="a", n=400, shift=0.0, gap=False):
    t = np.linspace(0.0, 4.0, n)
    ref = np.column_stack([2 + np.cos(t) + shift, 2 + np.sin(t), 1 + 0.1 * t])
    flown = ref + np.column_stack([0.01 * np.sin(3 * t), 0.02 * np.cos(t), -0.005 * t])
    if gap:  # no reference for the first tenth (a flight's unlock and take-off)
        ref[: n // 10] = np.nan
    return ReplayPath(name=name, t_s=t, flown_m=flown, ref_m=ref)


def _scene(**kw):
    return ReplayScene(title="test scene", paths=(_path("a"), _path("b", shift=0.3, gap=True)),
                       obstacles_xy_m=[[1.0, 1.0], [3.0, 3.0], [1.0, 3.0]],
                       obstacle_radius_m=0.1, obstacle_seen=(True, False, True),
                       marks=(("closest approach", (1.1, 1.0, 1.0)),),
                       rings=(("20 cm circle", (2.0, 2.0, 1.0), 0.2),), **kw)


def _traces(fig, kind):
    return [t for t in fig.data if t.type == kind]


def test_the_figure_holds_the_paths_errors_box_obstacles_and_frames():
    scene = _scene()
    fig = replay.replay_figure(scene, frames=20, max_points=100)
    names = [t.name for t in fig.data]
    # each path: reference and flown in 3-D, three error traces; then the box, obstacles
    for p in scene.paths:
        assert f"{p.name}: reference" in names and f"{p.name}: flown" in names
        errs = [t for t in _traces(fig, "scatter") if t.legendgroup == p.name]
        assert len(errs) == 3
        keep = replay._thin(p.t_s.shape[0], 100)
        assert len(errs[0].x) == keep.size <= 100 and keep[-1] == p.t_s.shape[0] - 1
        for axis, tr in enumerate(errs):
            want = 100 * (p.flown_m[keep, axis] - p.ref_m[keep, axis])
            got = np.array([np.nan if v is None else v for v in tr.y], dtype=float)
            assert np.array_equal(np.isnan(got), np.isnan(want))
            assert np.allclose(got[~np.isnan(got)], want[~np.isnan(want)], rtol=0, atol=1e-12)
    box = fig.data[names.index("flight box")]
    assert sum(v is None for v in box.x) == 12  # twelve edges
    seen = fig.data[names.index("obstacle, seen")]
    unseen = fig.data[names.index("obstacle, never seen")]
    sides = replay.CYLINDER_SIDES
    assert len(seen.x) == 2 * 2 * sides and len(unseen.x) == 2 * sides
    assert len(seen.i) == 2 * 2 * sides  # two triangles per side, two cylinders
    assert max(seen.i + seen.j + seen.k) == len(seen.x) - 1
    assert np.allclose(np.hypot(np.array(unseen.x) - 3.0, np.array(unseen.y) - 3.0), 0.1)
    assert "closest approach" in names and "20 cm circle" in names
    # frames: every vehicle's marker at its flown position at the frame's time, and the
    # error panels' time cursor there
    assert len(fig.frames) == 20 and len(fig.layout.sliders[0].steps) == 20
    times = np.linspace(0.0, 4.0, 20)
    for k in (0, 7, 19):
        fr = fig.frames[k]
        for p, tr in zip(scene.paths, fr.data, strict=True):
            j = min(int(np.searchsorted(p.t_s, times[k])), p.t_s.shape[0] - 1)
            assert (tr.x[0], tr.y[0], tr.z[0]) == tuple(p.flown_m[j])
        assert [s.x0 for s in fr.layout.shapes] == [times[k]] * 3
    markers = list(fig.frames[0].traces)
    assert all(fig.data[i].mode == "markers" for i in markers)


def test_trackers_on_one_trajectory_share_one_reference_line():
    a, b = _path("lqr"), _path("pid")
    b = ReplayPath(name="pid", t_s=b.t_s, flown_m=b.flown_m + 0.05, ref_m=a.ref_m)
    fig = replay.replay_figure(ReplayScene(title="t", paths=(a, b)), frames=5)
    names = [t.name for t in fig.data]
    assert names.count("reference") == 1 and "lqr: reference" not in names


def test_the_file_is_one_self_contained_page(tmp_path):
    out = tmp_path / "r.html"
    replay.write_replay_html(_scene(), out, frames=10)
    html = out.read_text()
    assert "<html>" in html[:100] and "<title>test scene</title>" in html
    assert not re.search(r"<script[^>]+src=", html)  # plotly.js embedded, nothing fetched
    assert f"plotly.js v{plotly.__version__}"[:12] in html or "Plotly" in html
    assert [p.name for p in tmp_path.iterdir()] == ["r.html"]  # no temporary file left


@pytest.mark.parametrize(("kw", "field"), [
    ({"paths": ()}, "ReplayScene.paths"),
    ({"box_m": [[0, 0, 0], [4, 4, 0]]}, "ReplayScene.box_m"),
    ({"obstacles_xy_m": [[1, 1]], "obstacle_radius_m": 0.0}, "obstacle_radius_m"),
    ({"obstacles_xy_m": [[1, 1]], "obstacle_radius_m": 0.1, "obstacle_seen": (True, False)},
     "obstacle_seen"),
])
def test_bad_scenes_are_refused_naming_the_field(kw, field):
    base = {"title": "t", "paths": (_path(),)}
    with pytest.raises(ConfigError, match=field):
        ReplayScene(**{**base, **kw})


def test_bad_paths_are_refused_naming_the_field():
    t = np.linspace(0, 1, 5)
    with pytest.raises(ConfigError, match=r"ReplayPath\.flown_m"):
        ReplayPath(name="a", t_s=t, flown_m=np.zeros((4, 3)), ref_m=np.zeros((5, 3)))
    with pytest.raises(ConfigError, match="must increase"):
        ReplayPath(name="a", t_s=t[::-1], flown_m=np.zeros((5, 3)), ref_m=np.zeros((5, 3)))


def test_without_plotly_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "plotly", None)
    with pytest.raises(MissingExtraError, match=r"'replay' extra: pip install"):
        replay.require_plotly()


# ------------------------------------------------------------ in a real browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# the page's own errors, and a move of the time slider's animation, made visible in the DOM
PROBE = """<script>
window.addEventListener("error", function (e) {
  document.documentElement.setAttribute("data-script-error", String(e.message)); });
window.addEventListener("load", function () {
  var gd = document.querySelector(".js-plotly-plot");
  Plotly.animate(gd, ["5"], {frame: {duration: 0, redraw: true}, transition: {duration: 0},
                             mode: "immediate"}).then(function () {
    document.documentElement.setAttribute("data-animated", "yes"); });
});
</script>"""


# .ci/run installs chromium and sets this: there the test must run, never skip
REQUIRED = os.environ.get("AGILETRACK_REQUIRE_BROWSER") == "1"


@pytest.mark.e2e
@pytest.mark.skipif(CHROMIUM is None and not REQUIRED,
                    reason="needs Debian's chromium (.ci/run installs it)")
def test_the_replay_renders_in_headless_chromium_without_a_script_error(tmp_path):
    assert CHROMIUM is not None, "AGILETRACK_REQUIRE_BROWSER=1 but no chromium on the PATH"
    out = tmp_path / "r.html"
    replay.write_replay_html(_scene(), out, frames=10)
    page = tmp_path / "probe.html"
    page.write_text(out.read_text().replace("<head>", "<head>" + PROBE, 1))
    r = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", f"--user-data-dir={tmp_path / 'u'}",
         "--window-size=1400,800", "--virtual-time-budget=10000", "--dump-dom",
         page.as_uri()], capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    dom = r.stdout
    root = re.search(r"<html[^>]*>", dom).group(0)  # where the probe writes what it saw
    assert "data-script-error" not in root, root
    assert 'data-animated="yes"' in root  # the slider's animation ran to its end
    assert 'class="main-svg"' in dom  # the 2-D error panels drew
    # the 3-D scene drew in WebGL (plotly puts a "no-webgl" notice in its place otherwise)
    assert 'class="gl-container"' in dom and "<canvas" in dom
    assert 'class="no-webgl"' not in dom
    assert dom.count('class="scatterlayer') >= 1 and "x error" in dom


def test_each_vehicle_s_heading_moves_with_the_slider():
    p = _path("a")
    yaw = np.linspace(0.0, math.pi, p.t_s.shape[0])
    p = ReplayPath(name="a", t_s=p.t_s, flown_m=p.flown_m, ref_m=p.ref_m, yaw_rad=yaw)
    fig = replay.replay_figure(ReplayScene(title="t", paths=(p,)), frames=5)
    times = np.linspace(0.0, 4.0, 5)
    for k in (0, 2, 4):
        marker, heading = fig.frames[k].data
        j = min(int(np.searchsorted(p.t_s, times[k])), p.t_s.shape[0] - 1)
        assert (marker.x[0], marker.y[0]) == (p.flown_m[j, 0], p.flown_m[j, 1])
        d = np.array([heading.x[1] - heading.x[0], heading.y[1] - heading.y[0]])
        assert np.allclose(d, replay.HEADING_LENGTH_M * np.array([np.cos(yaw[j]),
                                                                  np.sin(yaw[j])]))
    with pytest.raises(ConfigError, match=r"ReplayPath\.yaw_rad"):
        ReplayPath(name="a", t_s=p.t_s, flown_m=p.flown_m, ref_m=p.ref_m, yaw_rad=yaw[1:])
