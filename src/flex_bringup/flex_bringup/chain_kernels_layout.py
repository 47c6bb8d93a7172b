"""Constants shared by the compiled chain's kernels (:mod:`flex_bringup.chain_kernels`) and
their Python side (:mod:`flex_bringup.compiled_chain`): fault codes, kinds, the output
layout and how an offline run ended."""

from __future__ import annotations

__all__ = ["END_CHAIN", "END_FINISHED", "END_SIMULATION", "END_SLEW", "END_STATE",
           "END_TORQUE", "FAST_HINF", "FAST_LQR", "FAST_NONE", "F_FAST", "F_SLOW_INPUT",
           "F_SLOW_TORQUE", "F_SLOW_WEIGHTS", "F_SUM", "F_TRACKING", "F_TRAJECTORY", "OK",
           "OUT", "OUT_SIZE", "SLOW_CT", "SLOW_NN"]

#: Fault codes of :func:`chain_period` (0: answered) and the part that failed.
OK, F_TRAJECTORY, F_SLOW_INPUT, F_SLOW_WEIGHTS, F_SLOW_TORQUE, F_TRACKING, F_FAST, F_SUM = (
    0, 1, 2, 3, 4, 5, 6, 7)

#: Slow kinds (``slow_i[0]``): the NN (also its PD + robust ablation, F = G = 0) and
#: computed torque; fast kinds (``fast_i[0]``): H∞, LQR (no filter states), none.
SLOW_NN, SLOW_CT = 0, 1
FAST_HINF, FAST_LQR, FAST_NONE = 0, 1, 2

#: Layout of ``out``: θd (2), θ̇d (2), θ̈d (2), ū (2), u_f (2), u (2), e_f (2), ‖Ẑ‖, ‖Ŵ‖,
#: ‖V̂‖, f̂ (2), index of the gain-schedule point nearest θ2.
OUT = {"pos": slice(0, 2), "vel": slice(2, 4), "acc": slice(4, 6), "u_bar": slice(6, 8),
       "u_f": slice(8, 10), "u": slice(10, 12), "e_f": slice(12, 14), "z_norm": 14,
       "w_norm": 15, "v_norm": 16, "f_hat": slice(17, 19), "nearest": 19}
OUT_SIZE = 20

#: How an offline run ended (``offline_loop``'s third return value).
END_FINISHED, END_CHAIN, END_TORQUE, END_SLEW, END_SIMULATION, END_STATE = 0, 1, 2, 3, 4, 5
