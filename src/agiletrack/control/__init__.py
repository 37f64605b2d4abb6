"""Tracking controllers, selected by name (one module each, one interface:
:class:`~agiletrack.control.base.Controller`)."""

from __future__ import annotations

import functools

from agiletrack.control.base import Controller, Reference
from agiletrack.control.cem import CEMController
from agiletrack.control.geometric import GeometricController
from agiletrack.control.lqi import LQIController
from agiletrack.control.lqr import LQRController
from agiletrack.control.pid import PIDController
from agiletrack.core.errors import ConfigError


def _ppo(**kwargs):
    """The ppo tracker, imported on use (it shares the RL environment's observation code)."""
    from agiletrack.control.ppo import PPOController
    return PPOController(**kwargs)


# name -> factory; "-thesis" variants are the thesis-literal presets; "ppo-raw" is
# the shipped policy without the wall shield
CONTROLLERS = {
    "pid": PIDController,
    "lqr": LQRController,
    "lqi": LQIController,
    "geometric": GeometricController,
    "cem": CEMController,
    "ppo": _ppo,
    "ppo-raw": functools.partial(_ppo, shield=None),
    "ppo-nominal": functools.partial(_ppo, nominal=True),  # the policy trained on the nominal plant
    "lqr-thesis": functools.partial(LQRController, "thesis"),
    "lqi-thesis": functools.partial(LQIController, "thesis"),
}


# the trackers that run a policy file (``policy=PATH``)
POLICY_TRACKERS = ("ppo", "ppo-raw")


def make_controller(name: str, *, model_params=None, **kwargs) -> Controller:
    """A new controller by name; unknown names raise ``ValueError`` listing the choices.
    ``model_params``: the vehicle it believes in (a
    :class:`~agiletrack.core.params.CrazyflieParams`; default the class's, the ``cf21``)."""
    factory = CONTROLLERS.get(name)
    if factory is None:
        choices = ", ".join(sorted(CONTROLLERS))
        raise ConfigError(f"unknown controller {name!r}; choose from: {choices}")
    ctrl = factory(**kwargs)
    ctrl.name = name
    if model_params is not None:
        ctrl.model_params = model_params
    return ctrl


__all__ = ["CONTROLLERS", "POLICY_TRACKERS", "Controller", "Reference", "make_controller"]
