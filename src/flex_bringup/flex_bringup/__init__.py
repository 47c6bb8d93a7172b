"""Bringing the stack up: the deployments, the run script, the stack config and the Python API.

The Python API (:mod:`flex_bringup.api`) is re-exported here and imported on first use, so
``import flex_bringup`` stays cheap and imports no ROS: :func:`simulate`, :func:`run_stack`,
:func:`load_bag`, :func:`run_study` (``flex_bringup.api.study``: the name ``study`` is the
study's subpackage), :class:`StackRun` and :class:`Samples`.
"""

__all__ = ["Samples", "StackRun", "load_bag", "run_stack", "run_study", "simulate"]

_API = {"simulate": "simulate", "run_stack": "run_stack", "load_bag": "load_bag",
        "run_study": "study", "StackRun": "StackRun"}


def __getattr__(name):
    if name in _API:
        from . import api

        value = getattr(api, _API[name])
    elif name == "Samples":
        from flex_chain.samples import Samples as value
    else:
        raise AttributeError(f"module 'flex_bringup' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
