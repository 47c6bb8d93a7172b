"""The compiled control chain and the compiled offline loop (numba), composed of the kernels
of the four domain packages.

Do not import this module directly: :mod:`flex_chain.compiled` loads it from a copy
whose file name carries a hash of this file and of every kernel module it calls, because
numba's on-disk cache (``cache=True``) checks only the source file of the function it
compiled, never the functions that function calls: a changed plant kernel would otherwise
keep running its old machine code inside a cached chain.

:func:`chain_period` answers one plant state: reference → slow → tracking envelope → fast →
sum, the order of :class:`flex_chain.chain.ControlChain` (the Python reference), through
the same kernels the nodes call (:func:`flex_trajectory.kernels.sample_program`,
:func:`flex_slow_nn.kernels.nn_step_kernel` / ``ct_torque_kernel``,
:func:`flex_fast_hinf.kernels.fast_step_kernel`, the compiled plant's ``mass_bias`` and
``slow_terms``). It returns a fault code (0: answered) and writes its outputs into ``out``
(layout :data:`OUT`); the controller states (NN weights, the previous sample, the H∞ weight
filter) are arrays updated in place.

:func:`offline_loop` runs a whole lockstep run: the plant step (``zoh_rk4``), the loop's
rules (the envelope's torque check, saturation and slew, the slew-held stop, the state
envelope) and :func:`chain_period`, recording every row into preallocated arrays, with an
optional measurement delay (periods) and additive measurement noise (one row per period),
or on estimates: the plant's sensors (``measure_into``) and the estimator
(``estimator_step``) between the plant and the chain (:func:`_estimate`).

Written by hand: no library composes numba kernels into one loop for us.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from flex_estimator.kernels import estimator_step
from flex_fast_hinf.kernels import fast_step_kernel
from flex_plant_sim.compiled import (
    accel,
    all_finite,
    energy,
    mass_bias,
    slow_terms,
    tip_deflections,
    tip_position,
    zoh_rk4,
)
from flex_plant_sim.loop_kernels import limit_into, state_within, torque_within
from flex_plant_sim.sensors.kernels import measure_into
from flex_slow_nn.kernels import (
    ct_torque_kernel,
    nn_step_kernel,
    residual_step_kernel,
    sq_norms_kernel,
)
from flex_trajectory.kernels import sample_program

from .kernels_layout import (
    END_CHAIN,
    END_FINISHED,
    END_SIMULATION,
    END_SLEW,
    END_STATE,
    END_STOPPED,
    END_TORQUE,
    F_ESTIMATE,
    F_FAST,
    F_SLOW_INPUT,
    F_SLOW_TORQUE,
    F_SLOW_WEIGHTS,
    F_SUM,
    F_TRACKING,
    F_TRAJECTORY,
    FAST_NONE,
    OK,
    S_DROPPED,
    S_LIMITED,
    S_MISSED,
    S_OVERRUNS,
    S_SLEW_RUN,
    S_SLEWED,
    S_STEPS,
    S_T_END,
    S_T_FIRST,
    SLOW_NN,
    SLOW_RESIDUAL,
    ST_ANSWERED,
    ST_CHAIN,
    ST_HAS_STATE,
    ST_INTERVAL,
    ST_K,
    ST_LATENCY,
    ST_STAMP,
    ST_T0,
    ST_WORK,
)

_jit = njit(cache=True, nogil=True, error_model="numpy")

@_jit
def _keep_network_step(W, V, Wn, Vn, prev, xin, e_f, ub, f_hat, u_bar, out):
    """Keep a network step that :func:`chain_period` accepted (the NN and the residual set
    alike): the new weights into ``W``, ``V``; the input ``xin`` and ``e_f`` as the previous
    sample in ``prev``; ū, e_f and f̂ into ``u_bar`` and ``out``. Returns ‖Ŵ‖², ‖V̂‖²."""
    for i in range(W.shape[0]):
        for j in range(W.shape[1]):
            W[i, j] = Wn[i, j]
    for i in range(V.shape[0]):
        for j in range(V.shape[1]):
            V[i, j] = Vn[i, j]
    w2, v2 = sq_norms_kernel(W, V)
    prev[0] = 1.0
    for i in range(xin.shape[0]):
        prev[1 + i] = xin[i]
    prev[12] = e_f[0]
    prev[13] = e_f[1]
    for i in range(2):
        u_bar[i] = ub[i]
        out[12 + i] = e_f[i]
        out[17 + i] = f_hat[i]
    return w2, v2


@_jit
def chain_period(k, t, dt, x, traj, slow_i, slow_f, W, V, V0, prev, p_slow, fast_i,
                 p_fast, fast_J, fast_ks, Kw_inv, grid, K, L, x_w, Phi, Gam, limits, out):
    """Answer the (measured) plant state ``x`` of period ``k`` (time ``t`` [s]).

    Parameters
    ----------
    k : int
        Period index (a table program is read at row ``k``).
    t, dt : float
        Sample time and control period [s].
    x : ndarray (8 + 4m,)
        Measured plant state (layout of ``flex_plant_sim.types.state_slices``).
    traj : ndarray
        Trajectory program (:mod:`flex_trajectory.kernels`).
    slow_i : ndarray int64 (2,)
        [slow kind, feedback (0: link θ, 1: rotor α)].
    slow_f : ndarray (14,)
        [K_D (2), K_z (2), Λ (2), Z_M, F, G, κ, K_p, K_v, ω_n, β] (the residual set: K_z
        in slot 2, ω_n and the rotor-rate share β in 12-13).
    W, V, V0 : ndarray
        NN weights (updated in place; unused by computed torque) and the residual set's
        V̂(0) (the centre of its leakage).
    prev : ndarray (14,)
        [has a previous sample, its NN input (11; the residual set's 4 first), its e_f
        (2)] (updated in place).
    p_slow : ndarray
        Packed plant model of the computed-torque slow model.
    fast_i : ndarray int64 (1,)
        [fast kind].
    p_fast, fast_J, fast_ks, Kw_inv, grid, K, L, x_w, Phi, Gam : ndarray
        The fast controller's design model (packed), rotor inertias, joint stiffnesses,
        K_w⁻¹, schedule grid and gains, measurement selector, weight-filter state (updated
        in place) and its discretisation (see :func:`flex_fast_hinf.kernels.fast_step`).
    limits : ndarray (2,)
        [tracking envelope [rad], summer saturation [N m] (inf: none)].
    out : ndarray (20,)
        Outputs (layout :data:`OUT`).

    Returns
    -------
    int
        0, or the fault code of the part that failed (nothing after it ran).
    """
    n = x.shape[0]
    m = (n - 8) // 4
    o_alpha = 2 + 2 * m
    o_theta_dot = 4 + 2 * m
    o_alpha_dot = 6 + 4 * m
    ref = np.empty((3, 2))
    if not sample_program(traj, k, t, ref):
        return F_TRAJECTORY
    for f in range(3):
        for i in range(2):
            if not math.isfinite(ref[f, i]):
                return F_TRAJECTORY
            out[2 * f + i] = ref[f, i]
    # ---- slow: the sensor view (link θ or rotor α) and the tracking error on it
    if slow_i[1] == 0:
        o_s, o_sd = 0, o_theta_dot
    else:
        o_s, o_sd = o_alpha, o_alpha_dot
    theta = np.empty(2)
    theta_dot = np.empty(2)
    e = np.empty(2)
    e_dot = np.empty(2)
    for i in range(2):
        theta[i] = x[o_s + i]
        theta_dot[i] = x[o_sd + i]
        if not (math.isfinite(theta[i]) and math.isfinite(theta_dot[i])):
            return F_SLOW_INPUT
        e[i] = ref[0, i] - theta[i]
        e_dot[i] = ref[1, i] - theta_dot[i]
    u_bar = np.empty(2)
    if slow_i[0] == SLOW_NN:
        e_f = np.empty(2)
        for i in range(2):
            e_f[i] = e_dot[i] + slow_f[4 + i] * e[i]
        xin = np.empty(11)
        xin[0] = 1.0
        for i in range(2):
            xin[1 + i] = e[i]
            xin[3 + i] = e_dot[i]
            xin[5 + i] = ref[0, i]
            xin[7 + i] = ref[1, i]
            xin[9 + i] = ref[2, i]
        has_prev = prev[0] != 0.0
        if has_prev:
            x_prev = prev[1:12].copy()
            ef_prev = prev[12:14].copy()
        else:
            x_prev = xin
            ef_prev = e_f
        Wn, Vn, ub, f_hat, _ = nn_step_kernel(W, V, x_prev, ef_prev, has_prev, xin, e_f, dt,
                                              slow_f[7], slow_f[8], slow_f[9], slow_f[0:2],
                                              slow_f[2:4], slow_f[6])
        if not (all_finite(Wn.ravel()) and all_finite(Vn.ravel())):
            return F_SLOW_WEIGHTS
        w2, v2 = _keep_network_step(W, V, Wn, Vn, prev, xin, e_f, ub, f_hat, u_bar, out)
        out[14] = math.sqrt(w2 + v2)
        out[15] = math.sqrt(w2)
        out[16] = math.sqrt(v2)
    elif slow_i[0] == SLOW_RESIDUAL:
        omega_n = slow_f[12]
        beta = slow_f[13]
        if beta != 0.0:  # the rate error takes β of the rotor rate (an inner loop)
            for i in range(2):
                ad = x[o_alpha_dot + i]
                if not math.isfinite(ad):
                    return F_SLOW_INPUT
                e_dot[i] = ref[1, i] - ((1.0 - beta) * theta_dot[i] + beta * ad)
        e_f = np.empty(2)
        for i in range(2):
            e_f[i] = e_dot[i] + omega_n * e[i]
        xin = np.empty(4)
        for i in range(2):
            xin[i] = ref[1, i]
            xin[2 + i] = ref[2, i]
        Ms, f1 = slow_terms(p_slow, theta, theta_dot)
        if not (all_finite(Ms.ravel()) and all_finite(f1)):
            return F_SLOW_TORQUE
        has_prev = prev[0] != 0.0
        if has_prev:
            x_prev = prev[1:5].copy()
            ef_prev = prev[12:14].copy()
        else:
            x_prev = xin
            ef_prev = e_f
        Wn, Vn, ub, f_hat, z = residual_step_kernel(W, V, V0, x_prev, ef_prev, has_prev, xin,
                                                    e_f, dt, slow_f[7], slow_f[8], slow_f[9],
                                                    Ms, f1, e, e_dot, ref[2], omega_n,
                                                    slow_f[2], slow_f[6])
        if not (all_finite(Wn.ravel()) and all_finite(Vn.ravel()) and all_finite(ub)):
            return F_SLOW_WEIGHTS
        w2, v2 = _keep_network_step(W, V, Wn, Vn, prev, xin, e_f, ub, f_hat, u_bar, out)
        out[14] = z
        out[15] = math.sqrt(w2)
        out[16] = math.sqrt(v2)
    else:
        Ms, f1 = slow_terms(p_slow, theta, theta_dot)
        ub = ct_torque_kernel(Ms, f1, ref[2], e, e_dot, slow_f[10], slow_f[11])
        for i in range(2):
            if not math.isfinite(ub[i]):
                return F_SLOW_TORQUE
            u_bar[i] = ub[i]
            out[12 + i] = np.nan
            out[17 + i] = np.nan
        out[14] = np.nan
        out[15] = np.nan
        out[16] = np.nan
    out[6] = u_bar[0]
    out[7] = u_bar[1]
    # ---- the tracking envelope, on the measured link angles
    for i in range(2):
        et = ref[0, i] - x[i]
        if not math.isfinite(et) or abs(et) > limits[0]:
            return F_TRACKING
    # ---- fast
    u_f = np.zeros(2)
    out[19] = -1.0
    if fast_i[0] != FAST_NONE:
        th = x[0:2].copy()
        thd = x[o_theta_dot : o_theta_dot + 2].copy()
        q = x[2 : 2 + 2 * m].copy()
        q_dot = x[o_theta_dot + 2 : o_theta_dot + 2 + 2 * m].copy()
        delta = np.empty(2)
        delta_dot = np.empty(2)
        for i in range(2):
            delta[i] = x[o_alpha + i] - x[i]
            delta_dot[i] = x[o_alpha_dot + i] - x[o_theta_dot + i]
        half = 4 + 2 * int(p_fast[0])  # the design model's rigid state (θ, θ̇ only)
        xr = np.zeros(2 * half)
        xr[0] = th[0]
        xr[1] = th[1]
        xr[half] = thd[0]
        xr[half + 1] = thd[1]
        M, h = mass_bias(p_fast, xr)
        uf, xw_new, _, nearest, ok = fast_step_kernel(M, h, fast_J, fast_ks, Kw_inv, th[1],
                                                      u_bar, q, m, delta, q_dot, delta_dot,
                                                      grid, K, L, x_w, Phi, Gam)
        if not (ok and math.isfinite(th[0]) and math.isfinite(thd[0])
                and math.isfinite(thd[1]) and all_finite(q) and all_finite(q_dot)):
            return F_FAST
        for i in range(x_w.shape[0]):
            x_w[i] = xw_new[i]
        u_f[0] = uf[0]
        u_f[1] = uf[1]
        out[19] = nearest
    out[8] = u_f[0]
    out[9] = u_f[1]
    # ---- sum
    lim = limits[1]
    for i in range(2):
        u = u_bar[i] + u_f[i]
        if not math.isfinite(u):
            return F_SUM
        if lim < math.inf:
            u = min(max(u, -lim), lim)
        out[10 + i] = u
    return OK


@_jit
def _outputs(p, x, k, EN, TIPS):
    """Energy, end-effector position and tip deflections of state ``k``."""
    EN[k] = energy(p, x)
    tip = tip_position(p, x)
    v = tip_deflections(p, x)
    TIPS[k, 0] = tip[0]
    TIPS[k, 1] = tip[1]
    TIPS[k, 2] = v[0]
    TIPS[k, 3] = v[1]


@_jit
def _estimate(k, x, u, p_plant, s_kind, s_C, s_D, s_scale, s_bias, s_std, s_step, s_tip,
              s_accel, SW, e_grid, e_A, e_B, e_K, e_C, e_D, e_bias, z, zn, y, meas):
    """The sensors' reading ``y`` of the true state ``x`` of period ``k`` (torque ``u``
    over the period that ended at it; the noise row ``SW[k]``) and the estimator's update
    ``zn`` from ``z``; the estimate into ``meas``. False when the estimate is not finite."""
    xdot = accel(p_plant, x, u) if s_accel else x
    measure_into(s_kind, s_C, s_D, s_scale, s_bias, s_std, s_step, s_tip, x, xdot, u, SW[k],
                 y)
    ok = estimator_step(e_grid, e_A, e_B, e_K, e_C, e_D, e_bias, z, y, u, k > 0, zn)
    for i in range(meas.shape[0]):
        meas[i] = zn[i]
    return ok


@_jit
def offline_loop(n_steps, dt, loop_dt, p_plant, substeps, plant_limit, torque_max, du,
                 env, delay, noise, traj, slow_i, slow_f, W, V, V0, prev, p_slow, fast_i,
                 p_fast, fast_J, fast_ks, Kw_inv, grid, K, L, x_w, Phi, Gam, limits, X, UA, R,
                 EN, TIPS, probe_every, PW, PV, PN, est_on, s_kind, s_C, s_D, s_scale,
                 s_bias, s_std, s_step, s_tip, s_accel, SW, e_grid, e_A, e_B, e_K, e_C, e_D,
                 e_bias, z0, XH, YS):
    """A whole lockstep run (the rules of ``PlantLoop`` in lockstep, ``run_offline``'s order).

    Parameters
    ----------
    n_steps : int
        Periods to run: states 0..n_steps are published and answered.
    dt, loop_dt : float
        The chain's period (``t = k dt``) and the plant loop's (``period_ns · 1e-9``) [s].
    p_plant : ndarray
        Packed plant model.
    substeps : int
        RK4 substeps per period.
    plant_limit : float
        The simulator's own torque saturation [N m] (inf: none).
    torque_max, du : float
        Motor saturation [N m] and slew per period [N m].
    env : ndarray (7,)
        [command limit [N m] (inf unless a stop on saturation), θ max, speed max, δ max,
        tip max, slew-held stop time [s] (inf: none), unused].
    delay : int
        The chain answers state k from the measurement of state max(k − delay, 0).
    noise : ndarray (rows, nx)
        Added to each state as it is measured (rows 0: no noise).
    traj ... limits
        As :func:`chain_period`.
    X, UA : ndarray (n_steps + 1, nx), (n_steps + 1, 2)
        Out: states and the torque applied over the period ending at each.
    R : ndarray (n_steps + 1, 20)
        Out: each row's :func:`chain_period` outputs (left as given where not answered).
    EN : ndarray (n_steps + 1,)
        Out: energy T + V [J] of each state.
    TIPS : ndarray (n_steps + 1, 4)
        Out: end-effector position [m] (2) and link tip deflections v_i(l) [m] (2).
    probe_every : int
        Every that many periods (0: never) the slow network's weights after its step are
        copied into ``PW[k // probe_every]``, ``PV[...]`` (shapes (rows, *W.shape),
        (rows, *V.shape)); ``PN[0]`` counts the copies. The slow step has run when the
        chain answered or failed after it (tracking envelope, fast, sum).
    est_on : bool
        On estimates: the chain answers the estimator's state (``delay`` and ``noise``
        unused), from the sensor arrays ``s_*`` (``measure_into``; ``s_accel``: compute
        the accelerations), the noise ``SW`` (rows, ny), the schedule ``e_*``
        (``estimator_step``) and the initial estimate ``z0`` (nz,); ``XH`` (rows, nx) and
        ``YS`` (rows, ny) record the estimates and the readings.

    Returns
    -------
    rows : int
        States recorded.
    answered : int
        Rows answered by the chain.
    end : int
        How the run ended (END_* constants).
    code : int
        The chain's fault code (END_CHAIN), else 0.
    """
    nx = X.shape[1]
    m = (nx - 8) // 4
    x = X[0].copy()
    u_applied = np.zeros(2)
    ulim = np.empty(2)
    UA[0, 0] = 0.0
    UA[0, 1] = 0.0
    _outputs(p_plant, x, 0, EN, TIPS)
    h = loop_dt / substeps
    meas = np.empty(nx)
    slewed_run = 0
    k = 0
    with_noise = noise.shape[0] > 0
    z = z0.copy()
    zn = np.empty(z0.shape[0])
    y = np.empty(SW.shape[1])
    while True:
        if est_on:
            if not _estimate(k, x, u_applied, p_plant, s_kind, s_C, s_D, s_scale, s_bias,
                             s_std, s_step, s_tip, s_accel, SW, e_grid, e_A, e_B, e_K, e_C,
                             e_D, e_bias, z, zn, y, meas):
                return k + 1, k, END_CHAIN, F_ESTIMATE
            for i in range(z.shape[0]):
                z[i] = zn[i]
            for i in range(nx):
                XH[k, i] = meas[i]
            for i in range(y.shape[0]):
                YS[k, i] = y[i]
        else:
            j = k - delay if k > delay else 0
            for i in range(nx):
                meas[i] = X[j, i] + noise[j, i] if with_noise else X[j, i]
        code = chain_period(k, k * dt, dt, meas, traj, slow_i, slow_f, W, V, V0, prev, p_slow,
                            fast_i, p_fast, fast_J, fast_ks, Kw_inv, grid, K, L, x_w, Phi,
                            Gam, limits, R[k])
        if probe_every > 0 and k % probe_every == 0 and (
                code == OK or code == F_TRACKING or code == F_FAST or code == F_SUM):
            r = k // probe_every
            PW[r] = W
            PV[r] = V
            PN[0] = r + 1
        if code != OK:
            return k + 1, k, END_CHAIN, code
        if k >= n_steps:
            return k + 1, k + 1, END_FINISHED, 0
        u = R[k, 10:12]
        if not torque_within(u, env[0]):
            return k + 1, k + 1, END_TORQUE, 0
        slewed = limit_into(u, u_applied, torque_max, du, ulim)
        slewed_run = slewed_run + 1 if slewed else 0
        if slewed_run * loop_dt >= env[5]:
            return k + 1, k + 1, END_SLEW, 0
        u_int = ulim.copy()
        if plant_limit < math.inf:
            for i in range(2):
                u_int[i] = min(max(u_int[i], -plant_limit), plant_limit)
        xn = zoh_rk4(p_plant, x, u_int, h, substeps)
        if not all_finite(xn):
            return k + 1, k + 1, END_SIMULATION, 0
        x = xn
        u_applied[0] = ulim[0]
        u_applied[1] = ulim[1]
        k += 1
        for i in range(nx):
            X[k, i] = x[i]
        UA[k, 0] = u_applied[0]
        UA[k, 1] = u_applied[1]
        _outputs(p_plant, x, k, EN, TIPS)
        if not state_within(x, m, TIPS[k, 2:4], env[1:5]):
            return k + 1, k, END_STATE, 0


# ---------------------------------------------------------------------------- real time
# The chained loop's clock and sleep, without the GIL: clock_gettime and clock_nanosleep
# (CLOCK_MONOTONIC, the clock of time.monotonic_ns) called from compiled code. numba offers
# no clock; an intrinsic declaring the C functions by name keeps the machine code cacheable
# (the symbols are resolved when the cache is loaded, as for libm's).
_CLOCK_MONOTONIC = 1
_TIMER_ABSTIME = 1


def _timespec_ptr(context, builder, arr_type, arr):
    ary = context.make_array(arr_type)(context, builder, arr)
    return builder.bitcast(ary.data, ir.IntType(8).as_pointer())


@intrinsic
def _clock_gettime(typingctx, buf):
    """clock_gettime(CLOCK_MONOTONIC, buf) into an int64 array [sec, nsec]."""
    if not (isinstance(buf, types.Array) and buf.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32), ir.IntType(8).as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        clk = ir.Constant(ir.IntType(32), _CLOCK_MONOTONIC)
        return builder.call(fn, [clk, _timespec_ptr(context, builder, signature.args[0],
                                                    args[0])])

    return types.int32(buf), codegen


@intrinsic
def _clock_sleep_until(typingctx, buf):
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, buf, NULL): sleep until [sec, nsec]."""
    if not (isinstance(buf, types.Array) and buf.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        i32, vp = ir.IntType(32), ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(i32, [i32, i32, vp, vp])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_nanosleep")
        return builder.call(fn, [ir.Constant(i32, _CLOCK_MONOTONIC),
                                 ir.Constant(i32, _TIMER_ABSTIME),
                                 _timespec_ptr(context, builder, signature.args[0], args[0]),
                                 ir.Constant(vp, None)])

    return types.int32(buf), codegen


@intrinsic
def _fence(typingctx):
    """A full memory fence: the ring's rows are written before its head moves."""

    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()

    return types.none(), codegen


@intrinsic
def _volatile_load(typingctx, arr, i):
    """arr[i] read from memory every time, an acquire load (another thread writes it)."""
    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, signature.args[0], ary, [args[1]])
        return builder.load_atomic(ptr, "acquire", 8)

    return arr.dtype(arr, i), codegen


@intrinsic
def _volatile_store(typingctx, arr, i, value):
    """arr[i] = value, a release store (another thread reads it: what was written before
    is visible to it first)."""
    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = cgutils.get_item_pointer(context, builder, signature.args[0], ary, [args[1]])
        val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        builder.store_atomic(val, ptr, "release", 8)
        return context.get_dummy_value()

    return types.none(arr, i, value), codegen


@_jit
def monotonic_ns(ts):
    """The monotonic clock [ns] (``time.monotonic_ns``'s), read without the GIL."""
    _clock_gettime(ts)
    return ts[0] * 1_000_000_000 + ts[1]


@_jit
def _sleep_until(ts, t_ns):
    ts[0] = t_ns // 1_000_000_000
    ts[1] = t_ns % 1_000_000_000
    _clock_sleep_until(ts)


@_jit
def _slot(head, tail, ctrl, cap, realtime, stats, ts):
    """The ring row for the next record: realtime never waits (a full ring drops the record
    into the spare row ``cap``, counted); lockstep waits for the consumer (-1: stopped)."""
    while _volatile_load(head, 0) - _volatile_load(tail, 0) >= cap:
        if realtime:
            stats[S_DROPPED] += 1.0
            return cap
        if _volatile_load(ctrl, 0) != 0:
            return -1
        _sleep_until(ts, monotonic_ns(ts) + 200_000)
    return _volatile_load(head, 0) % cap


@_jit
def _commit(head, row, cap):
    if row < cap:  # not the spare row of a dropped record
        _fence()
        _volatile_store(head, 0, _volatile_load(head, 0) + 1)


@_jit
def chained_loop(realtime, n_steps, k, x, dt, loop_dt, period_ns, spin_ns, catchup_ns,
                 p_plant, substeps, plant_limit, torque_max, du, env, progs, psel, slow_i,
                 slow_f, W, V, V0, prev, p_slow, fast_i, p_fast, fast_J, fast_ks, Kw_inv,
                 grid, K, L, x_w, Phi, Gam, limits, SX, SUA, SR, ST, head, tail, ctrl, stats,
                 clock_stamps, stamp0, stamp_offset, est_on, s_kind, s_C, s_D, s_scale,
                 s_bias, s_std, s_step, s_tip, s_accel, SW, e_grid, e_A, e_B, e_K, e_C, e_D,
                 e_bias, z0, SXH, SY):
    """The chained deployment's loop from state ``k`` (already published) to the end of the
    run, in one call without the GIL.

    Per period (realtime: at each deadline of a steady ``period_ns`` schedule; lockstep: at
    once): the plant steps with the chain's answer to its state (the rules of PlantLoop:
    the envelope's torque check, saturation and slew, the slew-held stop, the state
    envelope), then :func:`chain_period` answers the new state. Every state and answer
    goes into the ring (``SX``, ``SUA``, ``SR``, ``ST``; ``head`` counts the records,
    ``tail`` the ones the consumer took): in realtime a full ring drops the record
    (counted), in lockstep the loop waits. ``ctrl[0] != 0`` stops it.

    Parameters
    ----------
    realtime : bool
    n_steps : int
        Periods of the run (realtime ends after publishing state n_steps; lockstep after
        answering it, as PlantLoop).
    k : int
        The published state's period; ``x`` (nx,) its state (updated in place to the last).
    dt, loop_dt : float
        The chain's and the plant loop's period [s]; ``period_ns`` the same [ns].
    spin_ns : int
        Spin on the clock this long before each deadline instead of sleeping [ns].
    catchup_ns : int
        A period that starts late by at most this much runs at once, and so do the next
        until the loop is back on its schedule (sim time stays locked to the wall clock, as
        in Gazebo's real-time update); later than that, the schedule restarts from now and
        the periods in between are lost (``S_MISSED``). A tick more than 1.5 periods after
        the previous one counts as an overrun (``S_OVERRUNS``) either way.
    p_plant ... du, env
        As :func:`offline_loop`. The torque applied over the period that ended at the
        published state is read from the ring's spare row, ``SUA[cap]``.
    progs, psel : ndarray (2, L), ndarray int64 (1,)
        Two trajectory programs (:mod:`flex_trajectory.kernels`) and which one runs: read
        at every period, so a goal at run time is a new program written into the other
        row and ``psel`` flipped (by another thread, between periods: the loop sees the
        whole of one program or the whole of the other).
    slow_i ... limits
        As :func:`chain_period`.
    SX, SUA, SR, ST : ndarray (cap + 1, ...)
        The ring (row ``cap`` is the spare row of dropped records).
    head, tail, ctrl : ndarray int64 (1,)
        Records written, records consumed, stop request.
    stats : ndarray (S_SIZE,)
        Counters (kernels_layout.S_*), updated in place.
    clock_stamps : bool
        Hardware style (realtime): each state is stamped with the clock,
        ``stamp0`` (the published state's, from the ROS clock) plus the time since the loop
        answered it, the plant steps over the measured time since the previous state
        (bounded to [0.1, 10] periods, with enough RK4 substeps), the chain's time is the
        stamp from ``stamp0`` and the run ends after ``n_steps`` periods of sim time; else
        state k is stamped ``k * period_ns`` (``stamp_offset`` unused: the caller's offset
        of the ROS clock to the monotonic one, kept for a caller that wants it).
    est_on ... SY
        On estimates, as :func:`offline_loop`'s (the noise row of period k is
        ``SW[k % rows]``); ``SXH``, ``SY`` (cap + 1, nx / ny) are ring columns too.

    Returns
    -------
    end : int
        How the run ended (END_* of kernels_layout, END_STOPPED for a stop).
    code : int
        The chain's fault code (END_CHAIN), else 0.
    k : int
        The newest state's period.
    """
    cap = SX.shape[0] - 1
    nx = x.shape[0]
    m = (nx - 8) // 4
    ts = np.zeros(2, dtype=np.int64)
    h = loop_dt / substeps
    ulim = np.empty(2)
    u_applied = SUA[cap].copy()  # the caller puts the published state's torque there
    slewed_run = int(stats[S_SLEW_RUN])
    meas = np.empty(nx)
    z = z0.copy()
    zn = np.empty(z0.shape[0])
    y = np.empty(SW.shape[1])
    n_w = SW.shape[0]
    stamp = stamp0
    t_sim = 0.0
    # ---- answer the published state
    row = _slot(head, tail, ctrl, cap, realtime, stats, ts)
    if row < 0:
        return END_STOPPED, 0, k
    t0 = monotonic_ns(ts)
    if est_on:
        if not _estimate(k % n_w, x, u_applied, p_plant, s_kind, s_C, s_D, s_scale, s_bias,
                         s_std, s_step, s_tip, s_accel, SW, e_grid, e_A, e_B, e_K, e_C, e_D,
                         e_bias, z, zn, y, meas):
            code = F_ESTIMATE
        else:
            code = OK
            for i in range(z.shape[0]):
                z[i] = zn[i]
            for i in range(nx):
                SXH[row, i] = meas[i]
            for i in range(y.shape[0]):
                SY[row, i] = y[i]
    else:
        code = OK
        for i in range(nx):
            meas[i] = x[i]
    if code == OK:
        code = chain_period(k, 0.0 if clock_stamps else k * dt, dt, meas,
                            progs[_volatile_load(psel, 0)], slow_i, slow_f, W, V, V0, prev,
                            p_slow, fast_i, p_fast, fast_J, fast_ks, Kw_inv, grid, K, L, x_w,
                            Phi, Gam, limits, SR[row])
    t1 = monotonic_ns(ts)
    stats[S_T_FIRST] = t1
    ST[row, ST_K] = k
    ST[row, ST_HAS_STATE] = 0
    ST[row, ST_ANSWERED] = 1 if code == OK else 0
    ST[row, ST_INTERVAL] = 0
    ST[row, ST_LATENCY] = t1 - t0
    ST[row, ST_WORK] = t1 - t0
    ST[row, ST_CHAIN] = t1 - t0
    ST[row, ST_T0] = t0
    ST[row, ST_STAMP] = stamp
    _commit(head, row, cap)
    if code != OK:
        stats[S_T_END] = t1
        return END_CHAIN, code, k
    u = SR[row, 10:12].copy()
    deadline = t1
    last_tick = -1
    t_first = t1  # the published state's time on the loop's clock
    t_prev = t1
    while True:
        if _volatile_load(ctrl, 0) != 0:
            stats[S_T_END] = monotonic_ns(ts)
            return END_STOPPED, 0, k
        interval = 0
        if realtime:
            deadline += period_ns
            now = monotonic_ns(ts)
            if deadline - now > spin_ns:
                _sleep_until(ts, deadline - spin_ns)
            while monotonic_ns(ts) < deadline:
                pass
            t0 = monotonic_ns(ts)
            late = t0 - deadline
            if late > catchup_ns:  # too far behind: restart the schedule, periods lost
                stats[S_MISSED] += late // period_ns
                deadline = t0
            if last_tick >= 0:
                interval = t0 - last_tick
                if interval > 1.5 * period_ns:
                    stats[S_OVERRUNS] += 1.0
            last_tick = t0
        else:
            t0 = monotonic_ns(ts)
        # ---- the plant: limits, step, envelope (PlantLoop._advance)
        if not torque_within(u, env[0]):
            stats[S_T_END] = t0
            return END_TORQUE, 0, k
        slewed = limit_into(u, u_applied, torque_max, du, ulim)
        stats[S_LIMITED] += 1.0
        if slewed:
            slewed_run += 1
            stats[S_SLEWED] += 1.0
        else:
            slewed_run = 0
        stats[S_SLEW_RUN] = slewed_run
        if slewed_run * loop_dt >= env[5]:
            stats[S_T_END] = t0
            return END_SLEW, 0, k
        u_int = ulim.copy()
        if plant_limit < math.inf:
            for i in range(2):
                u_int[i] = min(max(u_int[i], -plant_limit), plant_limit)
        if clock_stamps:  # the arm moved over the measured time since the previous state
            span = (t0 - t_prev) * 1e-9
            span = min(max(span, 0.1 * loop_dt), 10.0 * loop_dt)
            n_sub = max(substeps, int(math.ceil(substeps * span / loop_dt)))
            xn = zoh_rk4(p_plant, x, u_int, span / n_sub, n_sub)
            t_sim += span
            t_prev = t0
            stamp = stamp0 + (t0 - t_first)  # the clock's, from the published state's
        else:
            xn = zoh_rk4(p_plant, x, u_int, h, substeps)
            stamp = (k + 1) * period_ns
        if not all_finite(xn):
            stats[S_T_END] = t0
            return END_SIMULATION, 0, k
        for i in range(nx):
            x[i] = xn[i]
        u_applied[0] = ulim[0]
        u_applied[1] = ulim[1]
        k += 1
        stats[S_STEPS] += 1.0
        row = _slot(head, tail, ctrl, cap, realtime, stats, ts)
        if row < 0:
            stats[S_T_END] = monotonic_ns(ts)
            return END_STOPPED, 0, k
        for i in range(nx):
            SX[row, i] = x[i]
        SUA[row, 0] = u_applied[0]
        SUA[row, 1] = u_applied[1]
        ST[row, ST_K] = k
        ST[row, ST_HAS_STATE] = 1
        ST[row, ST_ANSWERED] = 0
        ST[row, ST_INTERVAL] = interval
        ST[row, ST_T0] = t0
        ST[row, ST_STAMP] = stamp
        v = tip_deflections(p_plant, x)
        ended = -1
        if not state_within(x, m, v, env[1:5]):
            ended = END_STATE
        elif realtime and ((k >= n_steps) if not clock_stamps
                           else (t_sim >= n_steps * loop_dt - 0.5 * loop_dt)):
            ended = END_FINISHED
        if ended >= 0:
            for i in range(SR.shape[1]):
                SR[row, i] = np.nan
            t2 = monotonic_ns(ts)
            ST[row, ST_WORK] = t2 - t0
            _commit(head, row, cap)
            stats[S_T_END] = t2
            return ended, 0, k
        # ---- the chain answers the new state (on estimates: the sensors and the estimator
        # first)
        t1 = monotonic_ns(ts)
        code = OK
        if est_on:
            if not _estimate(k % n_w, x, u_applied, p_plant, s_kind, s_C, s_D, s_scale,
                             s_bias, s_std, s_step, s_tip, s_accel, SW, e_grid, e_A, e_B, e_K,
                             e_C, e_D, e_bias, z, zn, y, meas):
                code = F_ESTIMATE
            else:
                for i in range(z.shape[0]):
                    z[i] = zn[i]
                for i in range(nx):
                    SXH[row, i] = meas[i]
                for i in range(y.shape[0]):
                    SY[row, i] = y[i]
        else:
            for i in range(nx):
                meas[i] = x[i]
        if code == OK:
            tau = (stamp - stamp0) * 1e-9 if clock_stamps else k * dt
            code = chain_period(k, tau, dt, meas, progs[_volatile_load(psel, 0)], slow_i,
                                slow_f, W, V, V0, prev, p_slow, fast_i, p_fast, fast_J,
                                fast_ks, Kw_inv, grid, K, L, x_w, Phi, Gam, limits, SR[row])
        t2 = monotonic_ns(ts)
        ST[row, ST_ANSWERED] = 1 if code == OK else 0
        ST[row, ST_LATENCY] = t2 - t1
        ST[row, ST_CHAIN] = t2 - t1
        ST[row, ST_WORK] = t2 - t0
        _commit(head, row, cap)
        if code != OK:
            stats[S_T_END] = t2
            return END_CHAIN, code, k
        if not realtime and k >= n_steps:
            stats[S_T_END] = t2
            return END_FINISHED, 0, k
        u[0] = SR[row, 10]
        u[1] = SR[row, 11]
