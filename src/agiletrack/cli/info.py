"""``agiletrack limits``: the vehicle's derived limits."""

from __future__ import annotations

import click

from agiletrack.cli.output import emit_json, print_table


@click.command()
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document.")
def limits(as_json):
    """The vehicle's derived limits (thesis §2.1, §2.3.2), computed from the parameters."""
    from agiletrack.core.params import CRAZYFLIE as p
    doc = {
        "hover_rpm": p.hover_rpm, "hover_pwm": p.hover_pwm,
        "weight_n": p.weight_n, "max_thrust_n": p.max_thrust_n,
        "motor_max_thrust_n": p.motor_max_thrust_n,
        "max_forward_speed_m_s": p.max_forward_speed_m_s,
        "max_climb_rate_m_s": p.max_climb_rate_m_s,
        "max_climb_rate_thesis_printed_m_s": 2.96,
        "a_max_at_rest_m_s2": p.a_max_m_s2(0.0), "a_max_at_0_7_m_s_m_s2": p.a_max_m_s2(0.7),
    }
    if as_json:
        emit_json(doc)
        return
    rows = [["limit", "value", "unit"],
            ["hover RPM (per motor)", f"{doc['hover_rpm']:.0f}", "rpm"],
            ["hover PWM (per motor)", f"{doc['hover_pwm']:.0f}", "pwm"],
            ["weight", f"{doc['weight_n']:.4f}", "N"],
            ["T_max (Table 2.2, feasibility)", f"{doc['max_thrust_n']:.5f}", "N"],
            ["motor thrust at full PWM", f"{doc['motor_max_thrust_n']:.4f}", "N"],
            ["max forward speed (Eq. 2.28b)", f"{doc['max_forward_speed_m_s']:.2f}", "m/s"],
            ["max climb rate (Eq. 2.28a)*", f"{doc['max_climb_rate_m_s']:.2f}", "m/s"],
            ["a_max at rest (Fig. 2.5)", f"{doc['a_max_at_rest_m_s2']:.2f}", "m/s^2"],
            ["a_max at 0.7 m/s", f"{doc['a_max_at_0_7_m_s_m_s2']:.2f}", "m/s^2"]]
    print_table("Crazyflie 2.1 derived limits", rows)
    click.echo("* the thesis prints 2.96 m/s; Table 2.2 gives 4.19 m/s through Eq. 2.28a.")
