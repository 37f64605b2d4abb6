"""``agiletrack firmware``: the firmware presets the simulated Crazyflie runs: their
constants (``show``) and their closed-loop step responses (``step``)."""

from __future__ import annotations

import enum

import click

from agiletrack.cli.options import (
    LibraryChoice,
    LibraryDefault,
    firmware_option,
    option,
    vehicle_option,
    vehicle_preset,
)
from agiletrack.cli.output import OutputPath, emit_json, print_table

STEP = "agiletrack.core.response"
METRICS = ("t63_s", "t90_s", "peak", "overshoot_pct", "value_at_end")


@click.group()
def firmware():
    """The firmware presets (thesis, legacy-2015, current): constants and step responses."""


def _plain(value):
    """A preset's constant as JSON: an enum as its value, a tuple as a list."""
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, tuple):
        return list(value)
    return value


def _shown(value) -> str:
    v = _plain(value)
    if isinstance(v, list):
        return ", ".join(f"{c:.6g}" for c in v)
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


@firmware.command("show")
@vehicle_option(help_text="The vehicle whose build of the preset is listed: cf21 or "
                          "cf21-brushless.")
@firmware_option(help_text="Preset to list.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def firmware_show(vehicle, firmware, as_json):
    """Every constant of a firmware preset with its unit and source (the file and line
    in the firmware's tag, the thesis equation, or the decision taken)."""
    from agiletrack.core.presets import describe_preset
    preset = vehicle_preset(vehicle, firmware)
    rows = describe_preset(preset)
    doc = {"firmware": preset.name.value, "vehicle": vehicle, "tag": preset.tag,
           "constants": {name: {"value": _plain(v), "unit": unit, "source": source}
                         for name, v, unit, source in rows}}
    if as_json:
        emit_json(doc)
        return
    from rich.console import Console
    from rich.table import Table
    from rich.text import Text  # plain text: "[s]" is not markup
    t = Table(title=Text(f"firmware preset {doc['firmware']}: {doc['tag']}"))
    # long values and sources fold onto more lines rather than lose their ends
    t.add_column("constant", justify="left", no_wrap=True)
    t.add_column(Text("value [unit]"), justify="left", overflow="fold", ratio=1)
    t.add_column("source", justify="left", overflow="fold", ratio=2)
    for name, v, unit, source in rows:
        t.add_row(Text(name), Text(f"{_shown(v)} [{unit}]" if unit else _shown(v)),
                  Text(source))
    Console().print(t)


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


@firmware.command("step")
@vehicle_option(help_text="The vehicle (its nominal model, its build of the preset): cf21 or "
                          "cf21-brushless.")
@firmware_option(help_text="Preset whose response is measured (the figure shows every "
                           "preset of the vehicle, this one highlighted).")
@click.option("--axis", type=LibraryChoice(f"{STEP}:StepAxis"), required=True,
              help="Setpoint field that steps: roll or pitch angle [deg], or yaw rate "
                   "[deg/s].")
@click.option("--amplitude", type=float, required=True,
              help="Step size, in the axis's unit (deg, or deg/s clockwise positive as cflib "
                   "sends it); nonzero, within the axis's limit.")
@option("--duration", type=float, default=LibraryDefault(f"{STEP}:step_response.duration_s"),
        show_default=True, help="How long the step is held [s].")
@click.option("--out", type=OutputPath(folder=True), default="agiletrack-firmware",
              show_default=True, help="Folder for the figure step-AXIS-FIRMWARE.png.")
@click.option("--no-figure", is_flag=True, help="Skip the PNG (and the other presets' runs).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def firmware_step(vehicle, firmware, axis, amplitude, duration, out, no_figure, as_json):
    """Closed-loop step response of a firmware preset from hover: t63, t90, peak,
    overshoot and final value; a figure comparing every preset on the same step."""
    from pathlib import Path

    from agiletrack.core.presets import PRESETS
    from agiletrack.core.response import step_response
    preset = vehicle_preset(vehicle, firmware)
    resp = step_response(preset, axis, amplitude, duration_s=duration)  # checks its inputs first
    metrics = resp.metrics()
    doc = {"firmware": preset.name.value, "vehicle": vehicle, "tag": preset.tag,
           "axis": resp.axis.value,
           "amplitude": resp.amplitude, "unit": resp.unit, "duration_s": duration, **metrics,
           "figure": None}
    if not no_figure:
        from agiletrack.experiments import figures as plots
        tail = "" if vehicle == "cf21" else f"-{vehicle}"  # the cf21's names as before
        path = Path(out) / f"step-{doc['axis']}-{doc['firmware']}{tail}.png"
        if vehicle == "cf21":  # every preset, this one highlighted
            responses = {name: resp if name == doc["firmware"] else
                         step_response(other, axis, amplitude, duration_s=duration)
                         for name, other in PRESETS.items()}
            plots.step_response_figure(responses, path, highlight=doc["firmware"])
        else:  # its own build against the cf21's preset of the same name
            own = f"{doc['firmware']}, {vehicle}"
            responses = {own: resp, f"{doc['firmware']}, cf21": step_response(
                PRESETS[doc["firmware"]], axis, amplitude, duration_s=duration)}
            plots.step_response_figure(responses, path, highlight=own,
                                       what=f"the {vehicle} against the cf21")
        doc["figure"] = str(path)
    if as_json:
        emit_json(doc)
        return
    unit = doc["unit"]
    print_table(f"{doc['firmware']} ({vehicle}): {doc['axis']} step of {amplitude:g} {unit}, held "
                f"{duration:g} s", [
                    ["metric", "value", "unit"],
                    ["t63 (63 % of the step)", _fmt(metrics["t63_s"], ".4f"), "s"],
                    ["t90 (90 % of the step)", _fmt(metrics["t90_s"], ".4f"), "s"],
                    ["peak", f"{metrics['peak']:.4g}", unit],
                    ["overshoot", f"{metrics['overshoot_pct']:.2f}", "%"],
                    ["value at the end", f"{metrics['value_at_end']:.4g}", unit]])
    if doc["figure"] is not None:
        click.echo(f"wrote {doc['figure']}")
