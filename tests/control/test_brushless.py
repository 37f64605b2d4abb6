"""Every registered tracker on the Crazyflie 2.1 Brushless: the thesis suite and a shape
outside it, on the vehicle's nominal plant and the realistic domain, believing the
brushless's own model (``slow``)."""

from __future__ import annotations

import numpy as np
import pytest

from agiletrack.control import CONTROLLERS, make_controller
from agiletrack.core.params import CRAZYFLIE, CRAZYFLIE_BRUSHLESS
from agiletrack.core.sim import SimConfig
from agiletrack.experiments.runner import run_batch
from agiletrack.reference.suites import shape_trajectory, thesis_suite

B = CRAZYFLIE_BRUSHLESS
# the thesis-literal gains and the firmware-style pid leave the box on the fastest runs on
# every vehicle (docs/results.md); every other tracker stays in it
LEAVE_THE_BOX = {"pid", "lqr-thesis", "lqi-thesis"}


@pytest.fixture(scope="module")
def trajectories():
    return [*thesis_suite(5), shape_trajectory("figure8")]


# every tracker on the nominal plant, one of each kind under the realistic domain (the full
# 500-run figures: docs/vehicles.md#results)
CASES = [(name, "nominal") for name in sorted(CONTROLLERS)] + [
    (name, "realistic") for name in ("cem", "geometric", "lqi", "ppo")]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "plant"), CASES)
def test_every_tracker_flies_the_brushless_without_a_crash(name, plant, trajectories):
    res = run_batch(make_controller(name, model_params=B), trajectories,
                    SimConfig(params=B, plant=plant), seed=2)
    assert not res.crashed.any()
    if name not in LEAVE_THE_BOX:
        assert not res.out_of_bounds.any()
        assert np.median(res.pos_rms_cm) < 3.0  # every tuned tracker: 0.5 to 2 cm here


def test_a_tracker_believing_another_vehicle_is_refused_at_reset(trajectories):
    """The trackers design on the flown firmware build with their own model: a cf21 model
    with the brushless's build is refused (ConfigError), not flown on a wrong design."""
    from agiletrack.core.errors import ConfigError
    cfg = SimConfig(params=B)
    with pytest.raises(ConfigError, match="cf21-brushless's build; the vehicle is cf21"):
        run_batch(make_controller("lqr", model_params=CRAZYFLIE), trajectories[:1], cfg)
    lighter = make_controller("lqr", model_params=B)  # its own model: flies
    assert not run_batch(lighter, trajectories[:1], cfg).crashed.any()
