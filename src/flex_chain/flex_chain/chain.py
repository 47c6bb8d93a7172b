"""The control chain for one state: reference → slow → fast → sum, in memory (ROS-free).

:class:`ControlChain` answers a plant state with the command u = ū + u_f, calling the four
cores in the order the lockstep stack runs them, and checks the tracking envelope. The
offline closed loop (:mod:`flex_chain.closed_loop`) gives it the bare cores; the chained
deployment (:mod:`flex_bringup.chained`) gives it the nodes' own ``step`` methods, so both
run the very code the separate processes run.
"""

from __future__ import annotations

import numpy as np

from flex_plant_sim.envelope import Envelope
from flex_plant_sim.types import ArmState

__all__ = ["ChainFault", "ControlChain"]


class ChainFault(RuntimeError):
    """A part of the chain left the envelope or failed; ``source`` names it."""

    def __init__(self, source: str, reason: str):
        super().__init__(f"{source}: {reason}")
        self.source, self.reason = source, reason


class ControlChain:
    """Answer plant states with commands.

    Parameters
    ----------
    reference : callable
        ``reference(stamp_ns, t) -> Reference``.
    slow : callable
        ``slow(stamp_ns, state, reference) -> u_bar`` [N m].
    fast : callable
        ``fast(stamp_ns, state, u_bar) -> u_f`` [N m].
    summer : callable
        ``summer(stamp_ns, u_bar, u_f) -> u`` [N m].
    modes : int
        Modes per link of the plant state.
    dt : float
        Control period [s]; state k has t = k * dt.
    period_ns : int
        Control period [ns].
    envelope : Envelope
        Its tracking bound is checked on every state.
    """

    def __init__(self, reference, slow, fast, summer, modes: int, dt: float, period_ns: int,
                 envelope: Envelope | None = None):
        self.reference, self.slow, self.fast, self.summer = reference, slow, fast, summer
        self.modes, self.dt, self.period_ns = int(modes), float(dt), int(period_ns)
        self.envelope = envelope if envelope is not None else Envelope()
        self.last = None  # (reference, u_bar, u_f, u) of the newest answer
        #: Stamp of the motion's start [ns]: the time of a state is its stamp from it (0:
        #: the simulator's stamps, k * period from 0).
        self.origin_ns = 0

    def answer(self, stamp_ns: int, x) -> np.ndarray:
        """The command u [N m] answering the state ``x`` stamped ``stamp_ns``.

        Raises
        ------
        ChainFault
            The tracking error left the envelope, or a core failed (non-finite values,
            overflow, a singular matrix); the message names the part.
        """
        tau_ns = int(stamp_ns) - self.origin_ns  # the motion's time: from its start
        k, rest = divmod(tau_ns, self.period_ns)
        t = k * self.dt if rest == 0 else tau_ns * 1e-9
        state = ArmState.from_vector(x, self.modes, t)
        try:
            ref = self.reference(stamp_ns, t)
        except (ValueError, FloatingPointError) as exc:
            raise ChainFault("trajectory", str(exc)) from exc
        try:
            u_bar = self.slow(stamp_ns, state, ref)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ChainFault("slow_controller", str(exc)) from exc
        why = self.envelope.check_tracking(ref.pos - state.theta)
        if why:
            raise ChainFault("slow_controller", f"{why} at t = {t:.3f} s")
        try:
            u_f = self.fast(stamp_ns, state, u_bar)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            raise ChainFault("fast_controller", str(exc)) from exc
        try:
            u = self.summer(stamp_ns, u_bar, u_f)
        except ValueError as exc:
            raise ChainFault("torque_summer", str(exc)) from exc
        self.last = (ref, u_bar, u_f, u)
        return u
