"""The firmware presets' step-response figure (``agiletrack firmware step``), drawn from
made-up responses: what is on the axes, and that the PNG is written whole."""

from __future__ import annotations

import numpy as np
import pytest

from agiletrack.core.presets import PRESET_NAMES, PRESETS
from agiletrack.core.response import StepAxis, StepResponse
from agiletrack.experiments import figures

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TAUS_S = {"thesis": 0.2, "legacy-2015": 0.25, "current": 0.1}
T63_S = {name: -tau * np.log(1.0 - 0.63) for name, tau in TAUS_S.items()}  # 0.994 tau


def first_order(name: str, axis: StepAxis, amplitude: float) -> StepResponse:
    """``amplitude * (1 - exp(-t / tau))`` sampled at the preset's main loop for 1 s
    (its 63 % time: :data:`T63_S`)."""
    preset = PRESETS[name]
    t = np.arange(preset.main_loop_hz + 1) / preset.main_loop_hz
    return StepResponse(firmware=preset, axis=axis, amplitude=amplitude, t_s=t,
                        value=amplitude * (1.0 - np.exp(-t / TAUS_S[name])))


@pytest.fixture
def drawn(monkeypatch):
    """``drawn(responses, path, highlight)``: the figure's axes, as saved."""
    saved = {}
    save = figures._save

    def keep(fig, path):
        saved["ax"] = fig.axes[0]
        saved["lines"] = list(fig.axes[0].get_lines())
        saved["legend"] = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        saved["texts"] = [t.get_text() for t in fig.axes[0].texts]
        saved["labels"] = (fig.axes[0].get_xlabel(), fig.axes[0].get_ylabel(),
                           fig.axes[0].get_title())
        saved["n_axes"] = len(fig.axes)
        save(fig, path)
    monkeypatch.setattr(figures, "_save", keep)

    def draw(responses, path, highlight):
        figures.step_response_figure(responses, path, highlight=highlight)
        return saved
    return draw


@pytest.mark.parametrize("axis, amplitude, unit", [
    (StepAxis.ROLL, 10.0, "deg"), (StepAxis.PITCH, -5.0, "deg"),
    (StepAxis.YAWRATE, 90.0, "deg/s")])
def test_every_preset_on_one_axes_the_requested_one_highlighted(axis, amplitude, unit, drawn,
                                                                tmp_path):
    responses = {name: first_order(name, axis, amplitude) for name in PRESET_NAMES}
    fig = drawn(responses, tmp_path / "step.png", "legacy-2015")
    assert fig["n_axes"] == 1
    by_label = {ln.get_label(): ln for ln in fig["lines"]}
    curves = {name: next(ln for label, ln in by_label.items() if label.startswith(f"{name}"))
              for name in PRESET_NAMES}
    for name, line in curves.items():  # each preset's own response, as given
        np.testing.assert_array_equal(line.get_xdata(), responses[name].t_s)
        np.testing.assert_array_equal(line.get_ydata(), responses[name].value)
    widths = {name: ln.get_linewidth() for name, ln in curves.items()}
    assert max(widths, key=widths.get) == "legacy-2015"
    assert sum(w == widths["legacy-2015"] for w in widths.values()) == 1
    assert "(requested)" in curves["legacy-2015"].get_label()
    assert all("(requested)" not in curves[n].get_label() for n in ("thesis", "current"))
    # the legend names every preset with its t63
    for name in PRESET_NAMES:
        entry = next(t for t in fig["legend"] if t.startswith(name))
        assert f"t63, t90 {1000 * T63_S[name]:.0f} ms, " in entry
    # the held setpoint and the 63 % / 90 % levels of the step
    levels = sorted({float(ln.get_ydata()[0]) for ln in fig["lines"]
                     if len(ln.get_ydata()) == 2 and ln.get_ydata()[0] == ln.get_ydata()[1]})
    assert levels == pytest.approx(sorted([0.63 * amplitude, 0.90 * amplitude]))
    assert any(np.array_equal(ln.get_ydata(), [0.0, amplitude, amplitude]) for ln in fig["lines"])
    assert {"63 % of the step", "90 % of the step"} <= set(fig["texts"])
    # the highlighted response's 63 % crossing is marked where it is
    marks = [ln for ln in fig["lines"] if ln.get_marker() == "o"
             and ln.get_color() == curves["legacy-2015"].get_color()]
    assert any(abs(ln.get_xdata()[0] - T63_S["legacy-2015"]) < 1e-4
               and ln.get_ydata()[0] == pytest.approx(0.63 * amplitude) for ln in marks)
    xlabel, ylabel, title = fig["labels"]
    assert "[s]" in xlabel and f"[{unit}]" in ylabel
    assert axis.value in title and f"{amplitude:g} {unit}" in title


def test_the_png_is_written_whole(tmp_path):
    responses = {name: first_order(name, StepAxis.ROLL, 10.0) for name in PRESET_NAMES}
    out = tmp_path / "figs" / "step.png"
    figures.step_response_figure(responses, out, highlight="thesis")
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in out.parent.iterdir()) == ["step.png"]  # no temporary left


def test_a_response_that_never_reaches_90_percent_is_drawn_without_its_mark(drawn, tmp_path):
    slow = first_order("thesis", StepAxis.ROLL, 10.0)
    slow = StepResponse(firmware=slow.firmware, axis=slow.axis, amplitude=10.0, t_s=slow.t_s,
                        value=0.8 * slow.value)  # settles at 80 % of the step
    fig = drawn({"thesis": slow}, tmp_path / "step.png", "thesis")
    entry = next(t for t in fig["legend"] if t.startswith("thesis"))
    assert ", -;" in entry  # t90 shown as "-"
    marks = [ln for ln in fig["lines"] if ln.get_marker() == "o"]
    assert len(marks) == 1 and marks[0].get_ydata()[0] == pytest.approx(6.3)
