"""The error of a malformed message (ROS-free, shared by :mod:`msgs` and :mod:`wire`)."""

from __future__ import annotations

__all__ = ["MessageError"]


class MessageError(ValueError):
    """A message (or an argument used to build one) is malformed.

    The text names the offending field, joint or type.
    """
