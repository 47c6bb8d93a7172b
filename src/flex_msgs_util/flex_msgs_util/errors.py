"""The errors of bad input (ROS-free): a malformed message (shared by :mod:`msgs` and
:mod:`wire`) and an invalid parameter or option (:mod:`params`, the cores' choices)."""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["ConfigError", "MessageError", "check_choice"]


class MessageError(ValueError):
    """A message (or an argument used to build one) is malformed.

    The text names the offending field, joint or type.
    """


class ConfigError(ValueError):
    """A parameter or option is invalid; the text names it, what is expected and the value."""


def _show(value) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def check_choice(field: str, value, choices: Sequence[str]):
    """Return ``value`` if it is one of ``choices``, else raise :class:`ConfigError`.

    The message reads ``<field>: expected one of 'a', 'b'; got 'c'``.
    """
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ConfigError(f"{field}: expected one of {listed}; got {_show(value)}")
    return value
