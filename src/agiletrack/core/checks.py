"""Small validation helpers shared by every layer's configuration checks."""

from __future__ import annotations

import enum
import numbers

from agiletrack.core.errors import ConfigError


def is_int(x) -> bool:
    """An integer (numpy integers too), never a bool."""
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def is_real(x) -> bool:
    """A real number (numpy scalars too), never a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def parse_enum(enum_cls: type[enum.Enum], value, field: str):
    """``value`` (a member of ``enum_cls`` or its value) as a member, or a
    :class:`ConfigError` naming ``field`` and the choices."""
    try:
        return enum_cls(value.value if isinstance(value, enum.Enum) else value)
    except ValueError:
        choices = ", ".join(m.value for m in enum_cls)
        raise ConfigError(f"{field}: unknown variant {value!r}; choose from: {choices}") from None
