"""``agiletrack fly --swarm`` (the synchronised pass) and ``fly --avoid`` (the avoidance
flight): the set-up (every check before anything is sent), the flight, the report."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from agiletrack.cli.output import emit_json, print_table


def _say(text: str) -> None:
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


def _names(text: str, flag: str) -> list[str]:
    items = [s.strip() for s in text.split(",")]
    if not items or any(not s for s in items):
        raise click.BadParameter(f"expected NAME,NAME,... with no empty entry, got {text!r}",
                                 param_hint=flag)
    seen = set()
    for s in items:
        if s in seen:
            raise click.BadParameter(f"{s} appears twice", param_hint=flag)
        seen.add(s)
    return items


def pose_source(uri, mocap, body, timeout_s: float, more_bodies=None):
    """The vehicle's pose source and, from motion capture, its first pose (opened here,
    ``more_bodies`` read on the same connection); the sitl's stream is opened later, after
    the link (``None``)."""
    from agiletrack.hardware import fly as fl
    if mocap is None:
        return fl.SitlPoseSource(*fl.sitl_pose_address(uri)), None
    kind, host = fl.parse_mocap(mocap)
    if not body:
        raise click.BadParameter("--mocap needs --body NAME", param_hint="--body")
    source = fl.MocapPoseSource(kind, host, body, bodies=[body, *(more_bodies or [])],
                                flag="--body/--obstacle-bodies" if more_bodies else "--body")
    try:
        return source, source.open(timeout_s)
    except BaseException:
        source.close()
        raise


def _stop_counter():
    import signal
    stops: list = []
    old = signal.signal(signal.SIGINT, lambda signum, frame: stops.append(signum))
    return stops, lambda: signal.signal(signal.SIGINT, old)


def fly_swarm_command(*, uris, bodies, mocap, controller, env, opts, meeting_point,
                      min_gap, timing, connect_timeout_s, log_file, out, html_file, as_json):
    """``fly --swarm``: connect every link, read every start, plan, fly, report."""
    from agiletrack.core._io import write_text
    from agiletrack.experiments.swarm import MAX_VEHICLES
    from agiletrack.hardware import fly as fl
    from agiletrack.hardware import swarm_flight as sf
    names = _names(uris, "--uris")
    if len(names) > MAX_VEHICLES:
        raise click.BadParameter(f"at most {MAX_VEHICLES} vehicles, got {len(names)}",
                                 param_hint="--uris")
    for u in names:
        fl.check_uri(u)
    body_names = _names(bodies, "--bodies") if bodies is not None else None
    if body_names is not None and len(body_names) != len(names):
        raise click.BadParameter(f"one rigid body per URI: {len(names)} URIs, "
                                 f"{len(body_names)} bodies", param_hint="--bodies")
    if not (min_gap >= 0 and min_gap < float("inf")):
        raise click.BadParameter(f"must be >= 0 s, got {min_gap}", param_hint="--min-gap")
    links, rig, sources = [], None, []
    try:
        if mocap is not None:
            kind, host = fl.parse_mocap(mocap)
            rig = fl.MocapPoseSource(kind, host, body_names[0], bodies=body_names,
                                     flag="--bodies")
            rig.open(connect_timeout_s)
            sources = [rig.view(b) for b in body_names]
        else:
            sources = [fl.SitlPoseSource(*fl.sitl_pose_address(u)) for u in names]
        links = sf.open_links(names, lambda u: fl.CflibLink(u, arm=opts.requires_arming,
                                                            flag="--uris"), connect_timeout_s)
        firsts = []
        for u, src in zip(names, sources, strict=True):
            if rig is None:
                try:
                    firsts.append(src.open(connect_timeout_s))
                except fl.FlyError:
                    raise fl.FlyError(f"--uris {u}: no pose from {src.name} within "
                                      f"{connect_timeout_s:g} s (is `agiletrack sitl` serving "
                                      "that vehicle?)") from None
            else:
                firsts.append(src.latest())
        ground = [f.pos_m for f in firsts]
        plan = sf.plan_pass(ground, controller, opts, env, meeting_point_m=meeting_point,
                            min_gap_s=min_gap, timing=timing)
        _say(f"connected to {len(names)} vehicles; pose from "
             f"{rig.name if rig is not None else 'their sitl pose streams'}")
        for i, v in enumerate(plan.schedule.slot_time_s):
            g = ground[i]
            _say(f"vehicle {i}: {names[i]} at ({g[0]:.2f}, {g[1]:.2f}) m, through the "
                 f"meeting point at t = {v:.0f} s (priority {int(plan.schedule.priority[i])})")
        stops, restore = _stop_counter()
        try:
            res = sf.fly_swarm(links, sources, plan, controller, env, opts, first_poses=firsts,
                               stop_requests=lambda: len(stops),
                               on_event=lambda i, t, text: _say(f"t={t:7.2f} s  vehicle {i}: "
                                                                f"{text}"))
        finally:
            restore()
    except KeyboardInterrupt:
        raise click.Abort() from None
    finally:
        for link in links:
            link.close(send_stop=link.sent > 0)
        for s in sources:
            s.close()
        if rig is not None:
            rig.close()
    doc = {k: v for k, v in res.report.items() if k != "recording"}
    doc["uris"] = names
    outp = Path(out)
    write_text(outp / "report.json", json.dumps(doc, indent=1))
    wrote = [outp / "report.json"]
    if log_file:
        stem = Path(log_file)
        for i, (log, legs) in enumerate(zip(res.logs, res.legs, strict=True)):
            path = stem.with_name(f"{stem.stem}.{i}{stem.suffix or '.csv'}")
            fl.write_flight_log(log, path, legs)
            wrote.append(path)
    if res.refused is None:
        from agiletrack.experiments import figures as plots
        plots.swarm_figures(res.report, outp / "top_view.png", outp / "xyz.png")
        wrote += [outp / "top_view.png", outp / "xyz.png"]
        if html_file:
            from agiletrack.experiments.replay import scene_from_swarm, write_replay_html
            write_replay_html(scene_from_swarm(res.report), html_file)
            wrote.append(html_file)
    if as_json:
        emit_json(doc)
    else:
        def f3(v, scale=1.0):
            return "-" if v is None else f"{scale * v:.3f}"
        rows = [["vehicle", "priority", "planned [s]", "actual [s]", "error [s]", "pass [cm]",
                 "in circle", "RMS [cm]", "completed"]]
        rows += [[v["vehicle"], v["priority"], f"{v['planned_time_s']:.0f}",
                  f3(v["actual_time_s"]), f3(v["timing_error_s"]),
                  f3(v["pass_distance_m"], 100.0), "yes" if v["inside_circle"] else "NO",
                  f3(v["rms_pos_cm"]), "yes" if v["completed"] else "NO"]
                 for v in doc["vehicles"]]
        print_table(f"{controller}: {len(names)} vehicles through {doc['meeting_point_m']} "
                    f"via cflib ({timing} timing, {doc['firmware']} firmware)", rows)
        sep = doc["min_separation_m"]
        lp = doc["loop"]
        click.echo(f"mean timing error {f3(doc['mean_timing_error_s'])} s; every pass in the "
                   f"circle: {'yes' if doc['all_inside_circle'] else 'NO'}; minimum "
                   f"separation {'-' if sep is None else f'{sep:.2f} m'}; loop period "
                   f"median / p99 {lp['period_ms']['median']:.2f} / "
                   f"{lp['period_ms']['p99']:.2f} ms, missed frames {lp['missed_frames']}")
        click.echo("wrote " + ", ".join(str(p) for p in wrote))
    if res.refused is not None:
        _say(f"agiletrack: flight not started: {res.refused}")
        sys.exit(1)
    if not res.completed:
        why = sorted({v["safety_event"] for v in doc["vehicles"] if v["safety_event"]})
        _say(f"agiletrack: flight ended early: {', '.join(why) or 'incomplete'}")
        sys.exit(1)


def fly_avoid_command(*, uri, mocap, body, avoid_file, obstacle_bodies,
                      obstacle_radius_m, goal, controller, env, opts, connect_timeout_s,
                      log_file, out, html_file, as_json):
    """``fly --avoid``: the obstacles, the vehicle's start, the plan, the flight."""
    from agiletrack.core._io import write_text
    from agiletrack.experiments.avoid import AvoidConfig, load_obstacles
    from agiletrack.hardware import avoid_flight as af
    from agiletrack.hardware import fly as fl
    fl.check_uri(uri)
    cfg = AvoidConfig()
    obstacles = load_obstacles(avoid_file) if avoid_file is not None else None
    obstacle_names = (_names(obstacle_bodies, "--obstacle-bodies")
                      if obstacle_bodies is not None else None)
    if obstacle_names is not None:
        af.obstacles_from_bodies({}, obstacle_radius_m, "--obstacle-bodies")  # the radius
    source = link = None
    try:
        source, first = pose_source(uri, mocap, body, connect_timeout_s, obstacle_names)
        if obstacle_names is not None:
            obstacles = af.obstacles_from_bodies(
                {b: source.latest(b).pos_m for b in obstacle_names}, obstacle_radius_m,
                f"--obstacle-bodies ({source.name})")
        link = fl.CflibLink(uri, arm=opts.requires_arming)
        link.open(connect_timeout_s)
        if first is None:
            first = source.open(connect_timeout_s)
        planner = af.plan_avoidance(first.pos_m, obstacles, env, opts, goal_xy_m=goal,
                                    config=cfg)
        goal_xy = planner.trajectory.evaluate(planner.trajectory.t_end_s)[0, :2]
        _say(f"connected to {uri}; pose from {source.name}; {len(obstacles.field.centers_m)} "
             f"obstacles from {obstacles.source}; goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) m")
        traj0 = planner.trajectory
        stops, restore = _stop_counter()
        try:
            res = fl.fly(link, source, traj0, controller, env, opts, first_pose=first,
                         stop_requests=lambda: len(stops), planner=planner,
                         on_event=lambda t, text: _say(f"t={t:7.2f} s  {text}"))
        finally:
            restore()
    except KeyboardInterrupt:
        raise click.Abort() from None
    finally:
        if link is not None:
            link.close(send_stop=link.sent > 0)
        if source is not None:
            source.close()
    rep = af.avoid_report(res, planner, goal_xy, obstacles, cfg)
    doc = res.metrics
    doc.update({"uri": uri, "avoid": rep, "events": res.events})
    outp = Path(out)
    write_text(outp / "metrics.json", json.dumps(doc, indent=1))
    wrote = [outp / "metrics.json"]
    if log_file:
        fl.write_flight_log(res.log, log_file, res.legs)
        wrote.append(log_file)
    trial = af.flown_trial(res, planner, traj0, rep, obstacles, cfg)
    if trial is not None:
        from agiletrack.experiments import figures as plots
        plots.avoid_figure(trial, outp / "avoid.png", cfg)
        wrote.append(outp / "avoid.png")
        if html_file:
            from agiletrack.experiments.replay import scene_from_avoid, write_replay_html
            write_replay_html(scene_from_avoid(trial, controller), html_file)
            wrote.append(html_file)
    if as_json:
        emit_json(doc)
    else:
        def ms(d):
            return "-" if d["median"] is None else \
                f"{d['median']:.3f} / {d['p99']:.2f} / {d['max']:.2f}"
        mc = rep["min_clearance_m"]
        rows = [["metric", "value"],
                ["reached goal", "yes" if rep["reached_goal"] else "NO"],
                ["collisions", str(rep["collisions"])],
                ["min clearance [cm]", "-" if mc is None else f"{100 * mc:.1f}"],
                ["obstacles seen / in the map", f"{rep['n_seen']} / {rep['n_obstacles']}"],
                ["re-plans, slow-down", f"{rep['replans']}, x{rep['slowdown']:g}"],
                ["re-planner ms median / p99 / max (wall)", ms(rep["planner_ms"])],
                ["re-planner ms median / p99 / max (CPU)", ms(rep["planner_cpu_ms"])],
                ["missed periods / frames", f"{rep['missed_periods']} / {rep['missed_frames']}"],
                ["tracking RMS [cm]", "-" if doc["rms"]["pos_cm"] is None
                 else f"{doc['rms']['pos_cm']:.2f}"]]
        print_table(f"{controller} avoiding {obstacles.source} via {uri} "
                    f"({doc['firmware']} firmware)", rows)
        click.echo("wrote " + ", ".join(str(p) for p in wrote))
    if not res.completed:
        _say(f"agiletrack: flight ended early: {res.safety_event}")
        sys.exit(1)
    if not rep["success"]:
        _say("agiletrack: the avoidance failed: " + (
            f"{rep['collisions']} collision(s)" if rep["collisions"] else "the goal missed"))
        sys.exit(1)
