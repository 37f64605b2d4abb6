"""``agiletrack sitl`` (virtual Crazyflies on UDP) and ``agiletrack fly`` (a flight
through cflib, on a Crazyflie or the sitl)."""

from __future__ import annotations

import json
import math
import sys

import click

from agiletrack.cli.options import (
    TRACKER,
    LibraryDefault,
    check_seed,
    check_vehicle_firmware,
    comma_separated,
    firmware_option,
    general,
    html_option,
    load_checked,
    option,
    parse_floats,
    plant_choice,
    plant_options,
    positive_int,
    vehicle_config,
    vehicle_model,
    vehicle_option,
)
from agiletrack.cli.output import OutputPath, emit_json, print_table

SITL = "agiletrack.hardware.sitl:VirtualCrazyflies"
MAX_CONNECT_TIMEOUT_S = 3600.0  # decision: an hour; the sockets' clocks overflow near 1e10 s
ENVELOPE = "agiletrack.hardware.fly:SafetyEnvelope"
OPTIONS = "agiletrack.hardware.fly:FlightOptions"


def _check_mission_flags(swarm, avoiding, uri, uris, traj_file, bodies, avoid_file,
                         obstacle_bodies, mocap, goal) -> None:
    """Which mission: one trajectory (--uri, --trajectory), the pass (--swarm, --uris)
    or the avoidance (--uri, --avoid or --obstacle-bodies); each flag with its mission."""
    def bad(text, hint):
        raise click.BadParameter(text, param_hint=hint)
    if swarm and avoiding:
        bad("fly one mission: --swarm or the avoidance, not both", "--swarm")
    if swarm:
        if uris is None:
            bad("--swarm needs --uris URI,URI,...", "--uris")
        for flag, v in (("--uri", uri), ("--trajectory", traj_file)):
            if v is not None:
                bad("not with --swarm (the plan is swarm's; the vehicles are --uris)", flag)
        if bodies is not None and mocap is None:
            bad("--bodies needs --mocap TYPE:HOST", "--bodies")
        if mocap is not None and bodies is None:
            bad("--swarm with --mocap needs --bodies NAME,NAME,... (one per URI)", "--bodies")
    else:
        for flag, v in (("--uris", uris), ("--bodies", bodies)):
            if v is not None:
                bad("only with --swarm", flag)
        if uri is None:
            bad("missing: the vehicle's URI", "--uri")
    if avoiding:
        if traj_file is not None:
            bad("not with --avoid (the trajectory is re-planned from the obstacles)",
                "--trajectory")
        if avoid_file is not None and obstacle_bodies is not None:
            bad("the obstacles come from --avoid FILE or --obstacle-bodies, not both",
                "--obstacle-bodies")
        if obstacle_bodies is not None and mocap is None:
            bad("--obstacle-bodies needs --mocap TYPE:HOST", "--obstacle-bodies")
    elif goal is not None:
        bad("only with --avoid or --obstacle-bodies", "--goal")
    if not swarm and not avoiding and traj_file is None:
        bad("missing: the trajectory to fly (or --swarm, or --avoid FILE)", "--trajectory")


def firmware_line(preset) -> str:
    """A preset in one line: ``current (2026.08, commit 54f31e24)``."""
    return f"{preset.name.value} ({preset.tag.replace(' (', ', ').removesuffix(')')})"


def _geofence_text(fence) -> str:
    return comma_separated((*fence.lo_m, *fence.hi_m), general)


def _coordinates(value: str, n: int, what: str, hint: str):
    """``n`` finite numbers from ``value``, or a usage error naming ``hint``."""
    v = parse_floats(value, n)
    if v is None or not all(math.isfinite(a) for a in v):
        raise click.BadParameter(f"expected {what} in metres, got {value!r}", param_hint=hint)
    return v


@click.command()
@option("--port", type=click.IntRange(1, 64535), default=LibraryDefault(f"{SITL}.port"),
        show_default=True,
        help="UDP port of vehicle 0 (vehicle i: PORT + i; pose stream: +1000).")
@option("--host", type=str, default=LibraryDefault(f"{SITL}.host"), show_default=True,
        help="Address to listen on.")
@option("--n", type=int, default=LibraryDefault(f"{SITL}.n"), show_default=True,
        callback=positive_int,  # the sitl's own check names no field
        help="Number of vehicles, on consecutive ports.")
@option("--start", "start_xy", type=str,
        default=LibraryDefault(f"{SITL}.start_m", lambda v: comma_separated(v, general)),
        show_default=True,
        help="x,y [m] of vehicle 0 on the ground; vehicle i is SPACING further along +y.")
@option("--spacing-m", type=float, default=LibraryDefault(f"{SITL}.spacing_m"),
        show_default=True)
@click.option("--layout", type=click.Choice(["line", "swarm"]), default="line",
              show_default=True,
              help="line: from --start, SPACING apart along +y; swarm: below the starts of "
                   "`agiletrack swarm --n N --seed LAYOUT_SEED --meeting-point P` (for fly "
                   "--swarm).")
@click.option("--layout-seed", type=int, default=0, show_default=True,
              help="With --layout swarm: swarm's --seed.")
@click.option("--meeting-point", type=str, default="2,2,1", show_default=True,
              help="With --layout swarm: swarm's --meeting-point, X,Y,Z [m].")
@click.option("--obstacles", "obstacles_file", type=str, default=None,
              help="Obstacle file (fly --avoid's; docs/spec.md): a vehicle touching a "
                   "cylinder is a collision event, counted in the summary.")
@vehicle_option(help_text="The virtual vehicles: cf21 or cf21-brushless (that one needs "
                          "arming: fly arms it). Pass the same --vehicle to fly.")
@firmware_option(help_text="Firmware preset the virtual vehicles run: their attitude stack and "
                           "their commander's thrust lock, thrust limits and watchdog "
                           "(current: locked until restart after the 2 s shutdown). Pass the "
                           "same preset as fly's --firmware (fly's default: current).")
@click.option("--duration-s", type=float, default=None,
              help="Stop after this many seconds (default: run until Ctrl-C or SIGTERM).")
@click.option("--pose-loss-after-s", type=float, default=None,
              help="Fault injection: stop the pose stream this long after the first thrust.")
@click.option("--pose-offset-after-s", type=float, default=None,
              help="Fault injection: shift the streamed position by --pose-offset-m then.")
@option("--pose-offset-m", type=str,
        default=LibraryDefault(f"{SITL}.pose_offset_m", lambda v: comma_separated(v, general)),
        show_default=True, help="dx,dy,dz [m].")
@click.option("--summary", "summary_file", type=OutputPath(), default=None,
              help="Write the session summary (events, setpoints, timing) as JSON on exit.")
@click.option("--log", "log_file", type=OutputPath(), default=None,
              help="Write vehicle 0's per-physics-step log (track's CSV format; the last "
                   "10 min at most) on exit.")
@plant_options(extra="Its latency, loss, motors, mass and wind act in the simulator, its "
                     "position and attitude noise in the pose stream.")
@option("--seed", type=int, default=LibraryDefault(f"{SITL}.seed"), show_default=True,
        help="Seed of the plant's draw per vehicle and of its sensing noise (with --plant "
             "or --domain).")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as one JSON document.")
def sitl(port, host, n, start_xy, spacing_m, layout, layout_seed, meeting_point,
         obstacles_file, vehicle, firmware, duration_s, pose_loss_after_s,
         pose_offset_after_s, pose_offset_m, summary_file, log_file, plant_file, domain, seed,
         as_json):
    """Virtual Crazyflies that cflib connects to over UDP (udp://HOST:PORT), in real time."""
    import signal

    from agiletrack.core._io import write_text
    from agiletrack.core._jit import real_time_threads
    from agiletrack.hardware.sitl import POSE_PORT_OFFSET, VirtualCrazyflies
    real_time_threads()
    # the start and the fault times go unchecked into the virtual vehicles
    start = _coordinates(start_xy, 2, "x,y", "--start")
    offset = parse_floats(pose_offset_m, 3)
    if offset is None:
        raise click.BadParameter(f"expected dx,dy,dz in metres, got {pose_offset_m!r}",
                                 param_hint="--pose-offset-m")
    for name, v in (("--duration-s", duration_s), ("--pose-loss-after-s", pose_loss_after_s),
                    ("--pose-offset-after-s", pose_offset_after_s)):
        if v is not None and not (0 <= v < float("inf")):
            raise click.BadParameter(f"must be a number >= 0, got {v}", param_hint=name)
    if not (spacing_m > 0 and spacing_m < float("inf")):  # vehicles side by side, apart
        raise click.BadParameter(f"must be a distance > 0 m, got {spacing_m}",
                                 param_hint="--spacing-m")
    check_seed(seed)
    config = vehicle_config(vehicle, firmware, plant=plant_choice(plant_file, domain))
    ground = None
    if layout == "swarm":
        from agiletrack.experiments.swarm import make_scenario
        check_seed(layout_seed, "--layout-seed")
        point = _coordinates(meeting_point, 3, "X,Y,Z", "--meeting-point")
        ground = make_scenario(n, point, seed=layout_seed).starts_m[:, :2]
    obstacles = None
    if obstacles_file is not None:
        from agiletrack.experiments.avoid import load_obstacles
        obstacles = load_obstacles(obstacles_file).field
    out = sys.stderr if as_json else sys.stdout

    def say(text):
        out.write(text + "\n")
        out.flush()

    from agiletrack.hardware.sitl import is_loopback
    if not is_loopback(host):
        click.echo(f"agiletrack: warning: --host {host} is not a loopback address: any machine "
                   "that reaches it can steer the virtual vehicles (the link has no "
                   "authentication); use 127.0.0.1 unless you mean it", err=True)
    srv = VirtualCrazyflies(n, host=host, port=port, start_m=start, spacing_m=spacing_m,
                            config=config, seed=seed,
                            pose_loss_after_s=pose_loss_after_s,
                            pose_offset_after_s=pose_offset_after_s, pose_offset_m=offset,
                            log=log_file is not None, ground_xy_m=ground, obstacles=obstacles,
                            on_event=lambda i, t, text: say(f"t={t:8.3f} s  vehicle {i}: {text}"))
    stop = []

    def handler(signum, frame):
        stop.append(signum)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def ready(uris):
        say(f"firmware: {firmware_line(srv.config.firmware)}")
        if not srv.config.plant.nominal:
            say(f"plant: {srv.config.plant.name} (seed {seed}; 'plant' in the summary)")
        if obstacles is not None:
            say(f"obstacles: {obstacles.centers_m.shape[0]} from {obstacles_file} (vehicle "
                f"radius {srv.vehicle_radius_m:g} m)")
        for i, u in enumerate(uris):
            at = srv.sim.state[i]
            say(f"vehicle {i}: {u} (pose stream: udp port {port + i + POSE_PORT_OFFSET}) at "
                f"({at[0]:.2f}, {at[1]:.2f}) m")
        say("ready")

    try:
        summary = srv.serve(duration_s=duration_s, should_stop=lambda: bool(stop),
                            on_ready=ready)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        srv.close()
    if summary_file:
        write_text(summary_file, json.dumps(summary, indent=1))
    if log_file:
        srv.write_log(log_file)
    if as_json:
        emit_json(summary)
    else:
        say(f"stopped after {summary['t_s']:.2f} s"
            + (f"; wrote {summary_file}" if summary_file else "")
            + (f", {log_file}" if log_file else ""))


@click.command()
@click.option("--uri", default=None,
              help="cflib URI: radio://0/80/2M/E7E7E7E7E7, or udp://127.0.0.1:19850 (sitl).")
@click.option("--trajectory", "traj_file", default=None,
              help="Trajectory file (JSON or CSV): fly it.")
@click.option("--swarm", is_flag=True,
              help="Fly the synchronised pass (swarm's plan from the vehicles' measured "
                   "starts) with the vehicles of --uris.")
@click.option("--uris", default=None, help="With --swarm: the vehicles' URIs, comma-separated.")
@click.option("--bodies", default=None,
              help="With --swarm and --mocap: their rigid bodies, comma-separated, in "
                   "--uris' order.")
@click.option("--meeting-point", type=str, default="2,2,1", show_default=True,
              help="With --swarm: centre of the 20 cm circle, X,Y,Z [m].")
@click.option("--min-gap", type=float, default=1.0, show_default=True,
              help="With --swarm: least time between two passes [s].")
@click.option("--timing", type=click.Choice(["tracker", "reference"]), default="tracker",
              show_default=True, help="With --swarm: as swarm's --timing.")
@click.option("--avoid", "avoid_file", default=None,
              help="Obstacle file (docs/spec.md): fly avoid's re-planned flight from where "
                   "the vehicle stands to --goal.")
@click.option("--obstacle-bodies", default=None,
              help="With --mocap: obstacles at these rigid bodies, comma-separated (instead "
                   "of --avoid FILE).")
@click.option("--obstacle-radius-m", type=float, default=0.05, show_default=True,
              help="With --obstacle-bodies: the cylinders' radius [m].")
@click.option("--goal", default=None,
              help="With --avoid: the goal X,Y [m] (default: the file's goal_m, else 3.5,3.5).")
@click.option("--controller", type=TRACKER, default="lqi", show_default=True,
              help="Tracker for the trajectory.")
@click.option("--mocap", default=None,
              help="Motion capture TYPE:HOST (motioncapture's names: vicon, optitrack, "
                   "qualisys, ...); default for udp:// URIs: the sitl's pose stream.")
@click.option("--body", default=None, help="Rigid-body name in the motion capture.")
@option("--geofence", type=str, default=LibraryDefault(f"{ENVELOPE}.geofence", _geofence_text),
        show_default=True,
        help="xmin,ymin,zmin,xmax,ymax,zmax [m]: leaving it starts a controlled descent.")
@option("--max-tilt-deg", type=float, default=LibraryDefault(f"{ENVELOPE}.max_tilt_deg"),
        show_default=True, help="Roll and pitch setpoints are each clipped to this.")
@option("--max-thrust-pwm", type=float, default=LibraryDefault(f"{ENVELOPE}.max_thrust_pwm"),
        show_default=True)
@option("--pose-timeout-s", type=float, default=LibraryDefault(f"{ENVELOPE}.pose_timeout_s"),
        show_default=True, help="No new pose for this long: blind descent.")
@option("--descent-speed-m-s", type=float,
        default=LibraryDefault(f"{ENVELOPE}.descent_speed_m_s"), show_default=True)
@option("--trip-tilt-deg", type=float, default=LibraryDefault(f"{ENVELOPE}.trip_tilt_deg"),
        show_default=True, help="Measured tilt over this: motors off.")
@option("--max-yawrate-deg-s", type=float,
        default=LibraryDefault(f"{ENVELOPE}.max_yawrate_deg_s"), show_default=True,
        help="Yaw-rate setpoints are clipped to this.")
@option("--hold-s", type=float, default=LibraryDefault(f"{OPTIONS}.hold_s"), show_default=True,
        help="Hover before and after the trajectory.")
@option("--transit-controller", type=TRACKER,
        default=LibraryDefault(f"{OPTIONS}.transit_controller"), show_default=True,
        help="Tracker for take-off, move, landing and descents.")
@option("--transit-speed-m-s", type=float,
        default=LibraryDefault(f"{OPTIONS}.transit_speed_m_s"), show_default=True,
        help="Peak speed of the take-off, move and landing legs.")
@option("--velocity-tau-s", type=float, default=LibraryDefault(f"{OPTIONS}.velocity_tau_s"),
        show_default=True, help="Time constant of the velocity low-pass filter.")
@vehicle_option(help_text="The Crazyflie flown: cf21 (the Crazyflie 2.1) or cf21-brushless (the "
                          "Crazyflie 2.1 Brushless: armed after connecting, disarmed at the "
                          "end); the trackers believe in its model and the thrust field is "
                          "its firmware build's unit.")
@firmware_option(default_ref=f"{OPTIONS}.firmware", documented=False,
                 help_text="Firmware preset the vehicle runs (what a Crazyflie flashed with a "
                           "release today runs: current); the trackers design for it and the "
                           "thrust field is its unit. Against the sitl, give the sitl the same.")
@click.option("--connect-timeout-s", type=float, default=5.0, show_default=True)
@click.option("--dry-run", is_flag=True, help="Run everything but send zero thrust.")
@click.option("--allow-infeasible", is_flag=True, help="Fly an infeasible trajectory anyway.")
@click.option("--log", "log_file", type=OutputPath(), default=None,
              help="Write a CSV log (track's columns), one row per control cycle.")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-fly",
              show_default=True,
              help="Folder for metrics.json and tracking.png (the trajectory leg).")
@html_option("the whole flight, in the geofence")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def fly(uri, traj_file, swarm, uris, bodies, meeting_point, min_gap, timing,
        avoid_file, obstacle_bodies, obstacle_radius_m, goal,
        controller, mocap, body, geofence, max_tilt_deg, max_thrust_pwm,
        pose_timeout_s, descent_speed_m_s, trip_tilt_deg, max_yawrate_deg_s, hold_s,
        transit_controller, transit_speed_m_s, velocity_tau_s, vehicle, firmware,
        connect_timeout_s,
        dry_run, allow_infeasible, log_file, out, html_file, as_json):
    """Fly a trajectory on a Crazyflie (or the sitl) through cflib: take off, track, land.

    With --swarm, several vehicles through the synchronised pass; with --avoid, the
    avoidance flight through an obstacle field."""
    import signal
    from pathlib import Path

    from agiletrack.core._io import write_text
    from agiletrack.core._jit import real_time_threads
    from agiletrack.core.sim import SimConfig
    from agiletrack.hardware import fly as fl
    real_time_threads()
    avoiding = avoid_file is not None or obstacle_bodies is not None
    _check_mission_flags(swarm, avoiding, uri, uris, traj_file, bodies, avoid_file,
                         obstacle_bodies, mocap, goal)
    # the flight options and the link take these unchecked
    if not (hold_s >= 0 and hold_s < float("inf")):
        raise click.BadParameter(f"must be >= 0, got {hold_s}", param_hint="--hold-s")
    if not (connect_timeout_s > 0 and connect_timeout_s <= MAX_CONNECT_TIMEOUT_S):
        raise click.BadParameter(f"must be in (0, {MAX_CONNECT_TIMEOUT_S:g}] s, got "
                                 f"{connect_timeout_s}", param_hint="--connect-timeout-s")
    check_vehicle_firmware(vehicle, firmware)
    env = fl.SafetyEnvelope(geofence=fl.Geofence.parse(geofence), max_tilt_deg=max_tilt_deg,
                            max_thrust_pwm=max_thrust_pwm, pose_timeout_s=pose_timeout_s,
                            descent_speed_m_s=descent_speed_m_s, trip_tilt_deg=trip_tilt_deg,
                            max_yawrate_deg_s=max_yawrate_deg_s)
    if not (transit_speed_m_s > 0 and transit_speed_m_s <= fl.MAX_TRANSIT_SPEED_M_S):
        raise click.BadParameter(f"must be in (0, {fl.MAX_TRANSIT_SPEED_M_S:g}] m/s, got "
                                 f"{transit_speed_m_s}", param_hint="--transit-speed-m-s")
    opts = fl.FlightOptions(hold_s=hold_s, transit_controller=transit_controller,
                            transit_speed_m_s=transit_speed_m_s,
                            velocity_tau_s=velocity_tau_s, dry_run=dry_run, firmware=firmware,
                            vehicle=vehicle)
    fl.PoseEstimator(velocity_tau_s)  # validates the time constant
    if swarm:
        from agiletrack.cli.missions import fly_swarm_command
        return fly_swarm_command(
            uris=uris, bodies=bodies, mocap=mocap, controller=controller, env=env, opts=opts,
            meeting_point=_coordinates(meeting_point, 3, "X,Y,Z", "--meeting-point"),
            min_gap=min_gap, timing=timing, connect_timeout_s=connect_timeout_s,
            log_file=log_file, out=out, html_file=html_file, as_json=as_json)
    if avoiding:
        from agiletrack.cli.missions import fly_avoid_command
        return fly_avoid_command(
            uri=uri, mocap=mocap, body=body, avoid_file=avoid_file,
            obstacle_bodies=obstacle_bodies, obstacle_radius_m=obstacle_radius_m,
            goal=None if goal is None else _coordinates(goal, 2, "X,Y", "--goal"),
            controller=controller, env=env, opts=opts, connect_timeout_s=connect_timeout_s,
            log_file=log_file, out=out, html_file=html_file, as_json=as_json)
    fl.check_uri(uri)
    traj, _ = load_checked(traj_file, allow_infeasible, vehicle_model(vehicle))
    fl.check_trajectory_in_fence(traj, env.geofence, SimConfig().control_dt_s)
    fl.check_trajectory_yaw_rate(traj, env.max_yawrate_deg_s, SimConfig().control_dt_s)
    err = sys.stderr

    def say(text):
        err.write(text + "\n")
        err.flush()

    source = link = None
    try:
        from agiletrack.cli.missions import pose_source
        source, first = pose_source(uri, mocap, body, connect_timeout_s)
        link = fl.CflibLink(uri, arm=opts.requires_arming)
        link.open(connect_timeout_s)
        # after the set-up's checks (bad input stays one line), before anything is sent
        say(f"firmware: {firmware_line(opts.firmware)}; pass --firmware to change")
        say(f"connected to {uri}; pose from {source.name}")
        if first is None:
            first = source.open(connect_timeout_s)
        stops = []
        old = signal.signal(signal.SIGINT, lambda signum, frame: stops.append(signum))
        try:
            res = fl.fly(link, source, traj, controller, env, opts, first_pose=first,
                         stop_requests=lambda: len(stops),
                         on_event=lambda t, text: say(f"t={t:7.2f} s  {text}"))
        finally:
            signal.signal(signal.SIGINT, old)
    except KeyboardInterrupt:
        raise click.Abort() from None
    finally:
        if link is not None:
            link.close()
        if source is not None:
            source.close()
    doc = res.metrics
    doc["trajectory"] = traj_file
    doc["uri"] = uri
    doc["events"] = res.events
    outp = Path(out)
    write_text(outp / "metrics.json", json.dumps(doc, indent=1))
    wrote = [outp / "metrics.json"]
    if log_file:  # the flight's record first: a figure that fails must not lose it
        fl.write_flight_log(res.log, log_file, res.legs)
        wrote.append(log_file)
    title = f"{traj_file}: {controller} via {uri}" + (" (dry run)" if dry_run else "")
    if doc["rms"]["x_cm"] is not None:  # the trajectory leg started
        from agiletrack.experiments import figures as plots
        plots.tracking_figure({controller: fl.flight_recording(res.log, res.legs)},
                              outp / "tracking.png", {controller: doc["rms"]}, title=title,
                              span_s=traj.duration_s)
        wrote.append(outp / "tracking.png")
    if html_file:
        from agiletrack.experiments.replay import (
            ReplayScene,
            scene_from_recordings,
            write_replay_html,
        )
        whole = scene_from_recordings({controller: fl.flight_recording(res.log, res.legs,
                                                                       None)}, title)
        write_replay_html(ReplayScene(title=whole.title, paths=whole.paths,
                                      box_m=[env.geofence.lo_m, env.geofence.hi_m]),
                          html_file)
        wrote.append(html_file)
    if as_json:
        emit_json(doc)
    else:
        r = doc["rms"]
        lp = doc["loop"]

        def f3(v):
            return "n/a" if v is None else f"{v:.3f}"
        rows = [["metric", "value"]] + [[k, f3(v)] for k, v in r.items()] + [
            ["max_pos_error_cm", f3(doc["max_pos_error_cm"])],
            ["crashed", str(doc["crashed"])], ["out_of_bounds", str(doc["out_of_bounds"])],
            ["ref_peak_accel_m_s2", f"{doc['ref_peak_accel_m_s2']:.3f}"],
            ["ref_peak_speed_m_s", f"{doc['ref_peak_speed_m_s']:.3f}"],
            ["control_ms mean / p99",
             f"{doc['control_ms']['mean']:.4f} / {doc['control_ms']['p99']:.4f}"],
            ["loop period ms median / p99",
             f"{lp['period_ms']['median']:.2f} / {lp['period_ms']['p99']:.2f}"],
            ["pose to setpoint ms median / p99",
             f"{lp['pose_to_setpoint_ms']['median']:.2f} / {lp['pose_to_setpoint_ms']['p99']:.2f}"],
            ["missed frames", str(lp["missed_frames"])]]
        print_table(f"{controller} on {traj_file} via {uri} ({doc['firmware']} firmware)"
                    + (" (dry run)" if dry_run else ""), rows)
        click.echo("wrote " + ", ".join(str(p) for p in wrote))
    if not res.completed:
        say(f"agiletrack: flight ended early: {res.safety_event}")
        sys.exit(1)
