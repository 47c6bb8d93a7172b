"""Constants shared by the compiled chain's kernels (:mod:`flex_chain.kernels`) and
their Python side (:mod:`flex_chain.compiled`): fault codes, kinds, the output
layout and how an offline run ended."""

from __future__ import annotations

__all__ = ["END_CHAIN", "END_FINISHED", "END_SIMULATION", "END_SLEW", "END_STATE", "END_STOPPED",
           "END_TORQUE", "FAST_HINF", "FAST_LQR", "FAST_NONE", "F_ESTIMATE", "F_FAST",
           "F_SLOW_INPUT", "F_SLOW_TORQUE", "F_SLOW_WEIGHTS", "F_SUM", "F_TRACKING",
           "F_TRAJECTORY", "OK", "OUT", "OUT_SIZE", "SLOW_CT", "SLOW_NN", "SLOW_RESIDUAL",
           "ST_ANSWERED", "ST_CHAIN", "ST_HAS_STATE", "ST_INTERVAL", "ST_K", "ST_LATENCY",
           "ST_SIZE", "ST_STAMP", "ST_T0", "ST_WORK", "S_DROPPED", "S_LIMITED", "S_MISSED",
           "S_OVERRUNS", "S_SIZE", "S_SLEWED", "S_SLEW_RUN", "S_STEPS", "S_T_END", "S_T_FIRST"]

#: Fault codes of :func:`chain_period` (0: answered) and the part that failed; the loops
#: add the estimator's (a non-finite estimate).
OK, F_TRAJECTORY, F_SLOW_INPUT, F_SLOW_WEIGHTS, F_SLOW_TORQUE, F_TRACKING, F_FAST, F_SUM = (
    0, 1, 2, 3, 4, 5, 6, 7)
F_ESTIMATE = 8

#: Slow kinds (``slow_i[0]``): the NN (also its PD + robust ablation, F = G = 0),
#: computed torque and the residual NN on the nominal inverse dynamics; fast kinds
#: (``fast_i[0]``): H∞, LQR (no filter states), none.
SLOW_NN, SLOW_CT, SLOW_RESIDUAL = 0, 1, 2
FAST_HINF, FAST_LQR, FAST_NONE = 0, 1, 2

#: Layout of ``out``: θd (2), θ̇d (2), θ̈d (2), ū (2), u_f (2), u (2), e_f (2), ‖Ẑ‖, ‖Ŵ‖,
#: ‖V̂‖, f̂ (2), index of the gain-schedule point nearest θ2.
OUT = {"pos": slice(0, 2), "vel": slice(2, 4), "acc": slice(4, 6), "u_bar": slice(6, 8),
       "u_f": slice(8, 10), "u": slice(10, 12), "e_f": slice(12, 14), "z_norm": 14,
       "w_norm": 15, "v_norm": 16, "f_hat": slice(17, 19), "nearest": 19}
OUT_SIZE = 20

#: How an offline run ended (``offline_loop``'s third return value).
END_FINISHED, END_CHAIN, END_TORQUE, END_SLEW, END_SIMULATION, END_STATE = 0, 1, 2, 3, 4, 5

#: The chained loop's ring of records (:func:`flex_chain.kernels.chained_loop`): per slot the
#: state (rows of ``SX``, ``SUA``), the chain's outputs answering it (``SR``, layout
#: :data:`OUT`) and these integers (``ST``): the state's period k, whether the slot carries
#: a new state (state 0 is published before the loop starts), whether the chain answered
#: it, the tick interval, the command latency (state to answer), the period's work and the
#: chain's part of it [ns], and the tick time (monotonic clock) [ns].
ST_K, ST_HAS_STATE, ST_ANSWERED, ST_INTERVAL, ST_LATENCY, ST_WORK, ST_CHAIN, ST_T0 = range(8)
#: ... and the state's stamp [ns] (k * period_ns, or the clock's in hardware style).
ST_STAMP = 8
ST_SIZE = 9

#: The chained loop's counters (``stats``, float64): steps, overruns, missed periods,
#: periods held by the slew-rate limit, limited commands, records dropped (the ring full
#: in realtime), the time of the first answer and of the end [ns], the consecutive
#: slew-held periods at the end.
(S_STEPS, S_OVERRUNS, S_MISSED, S_SLEWED, S_LIMITED, S_DROPPED, S_T_FIRST, S_T_END,
 S_SLEW_RUN) = range(9)
S_SIZE = 9

#: ``ctrl`` (int64): [stop requested]. How the chained loop ended besides END_*.
END_STOPPED = 6
