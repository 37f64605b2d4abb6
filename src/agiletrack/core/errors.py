"""agiletrack's errors: one base class, so that a caller (the command line above all)
can tell a problem with what it was given from a bug.

- :class:`AgiletrackError` is the base of every error agiletrack raises on purpose.
- :class:`MissingExtraError`: an optional dependency is missing (names the extra).
- :class:`ConfigError` is bad input to a library call: a parameter, option or
  configuration field out of range or of the wrong kind.  It also subclasses
  :class:`ValueError`, so code that catches ``ValueError`` (and the standard
  library's conventions) keeps working.

Messages name the field (``"SimConfig.control_hz: must ..."``), never a command-line
flag: the command line maps fields to its flags.
"""

from __future__ import annotations


class AgiletrackError(Exception):
    """Base of every error agiletrack raises on purpose (bad input, a refused file,
    a flight that cannot start); anything else escaping agiletrack is a bug."""


class ConfigError(AgiletrackError, ValueError):
    """A parameter, option or configuration field that is out of range or of the wrong
    kind; the message names the field."""


class MissingExtraError(AgiletrackError, ImportError):
    """An optional dependency is not installed; the message names the extra to install
    (``pip install "agiletrack[train]"``)."""
