"""Tracking controllers, selected by name (one module each, one interface:
:class:`~agiletrack.controllers.base.Controller`)."""

from __future__ import annotations

from .base import Controller, Reference
from .pid import PIDController

CONTROLLERS: dict[str, type[Controller]] = {
    PIDController.name: PIDController,
}


def make_controller(name: str, **kwargs) -> Controller:
    """A new controller by name; unknown names raise ``ValueError`` listing the choices."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise ValueError(f"unknown controller {name!r}; choose from: {', '.join(sorted(CONTROLLERS))}")
    return cls(**kwargs)


__all__ = ["CONTROLLERS", "Controller", "Reference", "make_controller"]
