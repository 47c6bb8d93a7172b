"""Compiled plant-loop rules (numba): the motor limits and the envelope's verdicts.

The compiled offline loop of ``flex_chain`` steps the plant with these in place of
:meth:`flex_plant_sim.loop.PlantLoop.limit` and :class:`flex_plant_sim.envelope.Envelope`,
which stay the reference (and build the messages: a kernel only says *whether* a value
leaves the envelope, the Python side then says *why*, with the same text as every other
run). Tests hold the verdicts equal over random and boundary values.
"""

from __future__ import annotations

import math

try:
    from numba import njit
except ImportError:  # numba missing: the compiled offline loop is not available
    njit = None

__all__ = ["AVAILABLE", "limit_into", "state_within", "torque_within"]


def _limit_into(u_cmd, u_prev, lim, du, out):
    """The torque the motors apply for the command ``u_cmd`` [N m] into ``out``: saturated
    at ±``lim``, then slewed by at most ``du`` [N m] from ``u_prev``. Returns True when the
    slew limit acted (as :meth:`PlantLoop.limit`, same float operations)."""
    slewed = False
    for i in range(2):
        u = min(max(u_cmd[i], -lim), lim)
        prev = u_prev[i]
        step = min(max(u - prev, -du), du)
        if step != u - prev:
            slewed = True
        out[i] = prev + step
    return slewed


def _torque_within(u, lim):
    """True if the command ``u`` (2,) is finite and within ±``lim`` [N m] (``inf``: only
    finite): :meth:`Envelope.check_torque` returns ''."""
    for i in range(2):
        if not math.isfinite(u[i]) or abs(u[i]) > lim:
            return False
    return True


def _state_within(x, m, v, env):
    """True if the state ``x`` and the link tip deflections ``v`` (2,) [m] are inside the
    envelope ``env`` = [θ max [rad], speed max [rad/s], δ max [rad], tip max [m]]:
    :meth:`Envelope.check_state` (without energy) returns ''."""
    n = 2 * m
    a = 2 + n
    d = 4 + n
    s = 6 + 2 * n
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    th, sp, dl, tv = env[0], env[1], env[2], env[3]
    for i in range(2):
        if abs(x[i]) > th or abs(x[d + i]) > sp or abs(x[s + i]) > sp:
            return False
        if abs(x[a + i] - x[i]) > dl:
            return False
        if not math.isfinite(v[i]) or abs(v[i]) > tv:
            return False
    return True


if njit is not None:
    _jit = njit(cache=True, nogil=True, error_model="numpy")
    limit_into = _jit(_limit_into)
    torque_within = _jit(_torque_within)
    state_within = _jit(_state_within)
    AVAILABLE = True
else:  # pragma: no cover - numba is a pinned dependency
    limit_into, torque_within, state_within = _limit_into, _torque_within, _state_within
    AVAILABLE = False
