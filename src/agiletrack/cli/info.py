"""``agiletrack limits``: the vehicle's derived limits."""

from __future__ import annotations

import click

from agiletrack.cli.options import vehicle_model, vehicle_option
from agiletrack.cli.output import emit_json, print_table


@click.command()
@vehicle_option(help_text="The vehicle: cf21 (the Crazyflie 2.1 of the thesis) or "
                          "cf21-brushless (the Crazyflie 2.1 Brushless).")
@click.option("--params", "show_params", is_flag=True,
              help="Also list every parameter of the vehicle with its unit and source.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def limits(vehicle, show_params, as_json):
    """The vehicle's derived limits (thesis §2.1, §2.3.2), computed from the parameters."""
    from agiletrack.core.params import describe
    p = vehicle_model(vehicle)
    cf21 = vehicle == "cf21"
    params = {name: {"value": v.value if hasattr(v, "value") else v, "unit": unit,
                     "source": source} for name, v, unit, source in describe(p)}
    doc = {
        "vehicle": vehicle, "mass_kg": p.mass_kg,
        "hover_rpm": p.hover_rpm, "hover_pwm": p.hover_pwm,
        "weight_n": p.weight_n, "max_thrust_n": p.max_thrust_n,
        "thrust_to_weight": p.max_thrust_n / p.weight_n,
        "motor_max_thrust_n": p.motor_max_thrust_n,
        "max_forward_speed_m_s": p.max_forward_speed_m_s,
        "max_climb_rate_m_s": p.max_climb_rate_m_s,
        **({"max_climb_rate_thesis_printed_m_s": 2.96} if cf21 else {}),
        "a_max_at_rest_m_s2": p.a_max_m_s2(0.0), "a_max_at_0_7_m_s_m_s2": p.a_max_m_s2(0.7),
    }
    if as_json:
        emit_json({**doc, "params": params} if show_params else doc)
        return
    duty = "PWM" if cf21 else "duty"
    rows = [["limit", "value", "unit"],
            ["hover RPM (per motor)", f"{doc['hover_rpm']:.0f}", "rpm"],
            [f"hover {duty} (per motor)", f"{doc['hover_pwm']:.0f}", "pwm"],
            ["mass", f"{1000 * doc['mass_kg']:.1f}", "g"],
            ["weight", f"{doc['weight_n']:.4f}", "N"],
            ["T_max (Table 2.2, feasibility)" if cf21 else "T_max (4 x THRUST_MAX, feasibility)",
             f"{doc['max_thrust_n']:.5f}", "N"],
            ["T_max / weight", f"{doc['thrust_to_weight']:.2f}", "1"],
            [f"motor thrust at full {duty}", f"{doc['motor_max_thrust_n']:.4f}", "N"],
            ["max forward speed (Eq. 2.28b)", f"{doc['max_forward_speed_m_s']:.2f}", "m/s"],
            ["max climb rate (Eq. 2.28a)" + ("*" if cf21 else ""),
             f"{doc['max_climb_rate_m_s']:.2f}", "m/s"],
            ["a_max at rest (Fig. 2.5)", f"{doc['a_max_at_rest_m_s2']:.2f}", "m/s^2"],
            ["a_max at 0.7 m/s", f"{doc['a_max_at_0_7_m_s_m_s2']:.2f}", "m/s^2"]]
    print_table(f"{p.title} derived limits", rows)
    if cf21:
        click.echo("* the thesis prints 2.96 m/s; Table 2.2 gives 4.19 m/s through Eq. 2.28a.")
    if show_params:
        from rich.console import Console
        from rich.table import Table
        from rich.text import Text
        t = Table(title=Text(f"{p.title} parameters"))
        t.add_column("parameter", no_wrap=True)
        t.add_column(Text("value [unit]"), overflow="fold", ratio=1)
        t.add_column("source", overflow="fold", ratio=2)
        for name, row in params.items():
            v = row["value"]
            shown = f"{v:.6g}" if isinstance(v, float) else str(v)
            t.add_row(Text(name), Text(f"{shown} [{row['unit']}]" if row["unit"] else shown),
                      Text(row["source"]))
        Console().print(t)
