"""The compiled control chain, Python side: its kernels, its arrays, one period, whole runs.

* :func:`kernels` loads :mod:`flex_chain.kernels` from a copy named after a hash of
  its source and of every kernel module it composes (numba's cache does not see changes in
  called functions; see that module).
* :func:`chain_arrays` reads the controller objects of a stack (the ones the nodes and the
  offline loop build: :class:`~flex_slow_nn.core.NNController`,
  :class:`~flex_slow_nn.core.ComputedTorqueController`, the fast H∞/LQR/none controllers,
  the summer) into the arrays the kernels take, and :meth:`ChainArrays.sync_back` writes
  the states back (so ``z_norm``, ``x_w``... of the objects stay true).
* :class:`CompiledChain` answers one state per call, like :class:`flex_chain.chain.
  ControlChain` (the reference it is tested against), in one compiled call: the chained
  deployment's loop.
* :func:`run_compiled` is the offline closed loop compiled end to end
  (:func:`flex_chain.closed_loop.run_offline` calls it).

ROS-free (a Dask worker of the study imports it without rclpy).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import kernels_layout as layout

__all__ = ["ChainArrays", "CompiledChain", "NotCompilable", "chain_arrays", "compilable",
           "kernels", "run_compiled"]


class NotCompilable(ValueError):
    """A stack the compiled chain does not cover (the caller uses the reference path)."""


# ---------------------------------------------------------------------------- the kernels
def _kernel_sources() -> list[Path]:
    """The chain's source and the source of every kernel module it calls."""
    import flex_estimator.kernels
    import flex_fast_hinf.kernels
    import flex_plant_sim.compiled
    import flex_plant_sim.loop_kernels
    import flex_plant_sim.sensors.kernels
    import flex_slow_nn.kernels
    import flex_trajectory.kernels

    from . import kernels_layout

    here = Path(__file__).with_name("kernels.py")
    mods = (kernels_layout, flex_plant_sim.compiled, flex_plant_sim.loop_kernels,
            flex_slow_nn.kernels, flex_fast_hinf.kernels, flex_trajectory.kernels,
            flex_plant_sim.sensors.kernels, flex_estimator.kernels)
    return [here, *(Path(m.__file__) for m in mods)]


def source_tag(sources) -> str:
    """16 hex digits of a SHA-256 over numba's version and the bytes of every source file:
    the name of the chain's copy changes whenever any of them does."""
    import numba

    digest = hashlib.sha256(numba.__version__.encode())
    for path in sources:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()[:16]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return False
    return os.access(folder, os.W_OK)


@functools.cache
def kernels():
    """The compiled chain's kernel module, loaded from its hash-named copy.

    The copy lives in this package's ``__pycache__`` (numba caches beside it), or in a
    per-user temporary folder when that is not writable.

    Raises
    ------
    ImportError
        If numba (or a kernel module) cannot be imported.
    """
    sources = _kernel_sources()
    tag = source_tag(sources)
    folder = sources[0].parent / "__pycache__"
    if not _writable(folder):
        folder = Path(tempfile.gettempdir()) / f"flexarm-numba-{os.getuid()}"
        folder.mkdir(parents=True, exist_ok=True)
    copy = folder / f"kernels_{tag}.py"
    if not copy.is_file():
        tmp = copy.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(sources[0].read_bytes())
        os.replace(tmp, copy)  # atomic: parallel workers may write it at once
    name = f"flex_chain._kernels_{tag}"
    spec = importlib.util.spec_from_file_location(name, copy)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def available() -> str:
    """'' when the compiled chain can run here, else why not (one line)."""
    try:
        kernels()
    except Exception as exc:  # noqa: BLE001 - numba missing or broken: reported, not raised
        return f"{type(exc).__name__}: {exc}"
    return ""


# ---------------------------------------------------------------------------- the arrays
def _f(a, shape=None):
    a = np.ascontiguousarray(a, dtype=np.float64)
    return a if shape is None else a.reshape(shape)


@dataclasses.dataclass
class ChainArrays:
    """Every array :func:`flex_chain.kernels.chain_period` takes, and the objects they came from.

    The state arrays (``W``, ``V``, ``prev``, ``x_w``) are the chain's own; :meth:`sync_back`
    copies them into the controller objects, :meth:`load` the other way.
    """

    traj: np.ndarray
    slow_i: np.ndarray
    slow_f: np.ndarray
    W: np.ndarray
    V: np.ndarray
    V0: np.ndarray
    prev: np.ndarray
    p_slow: np.ndarray
    fast_i: np.ndarray
    p_fast: np.ndarray
    fast_J: np.ndarray
    fast_ks: np.ndarray
    Kw_inv: np.ndarray
    grid: np.ndarray
    K: np.ndarray
    L: np.ndarray
    x_w: np.ndarray
    Phi: np.ndarray
    Gam: np.ndarray
    limits: np.ndarray
    slow: object = None
    fast: object = None

    def args(self) -> tuple:
        """The kernel arguments from ``traj`` to ``limits``, in order."""
        return (self.traj, self.slow_i, self.slow_f, self.W, self.V, self.V0, self.prev,
                self.p_slow,
                self.fast_i, self.p_fast, self.fast_J, self.fast_ks, self.Kw_inv, self.grid,
                self.K, self.L, self.x_w, self.Phi, self.Gam, self.limits)

    def load(self) -> None:
        """Take the controllers' current states (weights, previous sample, filter)."""
        from flex_slow_nn.core import NNController
        from flex_slow_nn.residual import ResidualNNController

        if isinstance(self.slow, NNController | ResidualNNController):
            self.W[...] = self.slow._W
            self.V[...] = self.slow._V
            prev = self.slow._prev
            self.prev[...] = 0.0
            if prev is not None:
                n = len(prev[0])
                self.prev[0] = 1.0
                self.prev[1:1 + n] = prev[0]
                self.prev[12:14] = prev[1]
        if self.x_w.size:
            self.x_w[...] = self.fast.x_w

    def sync_back(self, out: np.ndarray | None = None) -> None:
        """Write the chain's states (and, from ``out``, the last outputs) into the
        controller objects, so that they read as if they had run the steps themselves."""
        from flex_slow_nn.core import NNController
        from flex_slow_nn.residual import ResidualNNController

        from .kernels_layout import OUT

        if isinstance(self.slow, ResidualNNController) and self.prev[0]:
            c = self.slow
            c._W, c._V = self.W.copy(), self.V.copy()
            c._prev = (self.prev[1:5].copy(), self.prev[12:14].copy())
            if out is not None:
                c._z = float(out[OUT["z_norm"]])
                c._e_f = out[OUT["e_f"]].copy()
                c._f_hat = out[OUT["f_hat"]].copy()
                c._u_bar = out[OUT["u_bar"]].copy()
        if isinstance(self.slow, NNController) and self.prev[0]:
            c = self.slow
            c._W, c._V = self.W.copy(), self.V.copy()
            c._sq = None
            c._prev = (self.prev[1:12].copy(), self.prev[12:14].copy(), None)
            if out is not None:
                c._e_f = out[OUT["e_f"]].copy()
                c._f_hat = out[OUT["f_hat"]].copy()
                c._u_bar = out[OUT["u_bar"]].copy()
        if self.fast is not None and hasattr(self.fast, "u_f") and out is not None:
            from flex_fast_hinf.core import FastHinfController

            if isinstance(self.fast, FastHinfController):
                self.fast.x_w = self.x_w.copy()
                i = out[OUT["nearest"]]
                i = int(i) if np.isfinite(i) else -1
                if i >= 0:
                    self.fast.gamma = float(self.fast._gammas[i])
                    self.fast._nearest = i
            self.fast.u_f = out[OUT["u_f"]].copy()


def trajectory_program(trajectory, n_rows: int | None = None, dt: float | None = None):
    """A trajectory's program (``trajectory.program()``), or the table of its samples at
    ``k dt`` for ``k < n_rows`` (any object with ``sample(t)``)."""
    from flex_trajectory.kernels import table_program

    make = getattr(trajectory, "program", None)
    if callable(make):
        return _f(make())
    if n_rows is None or dt is None:
        raise NotCompilable(f"trajectory {type(trajectory).__name__} has no program()")
    samples = [trajectory.sample(k * dt) for k in range(n_rows)]
    return _f(table_program([s.pos for s in samples], [s.vel for s in samples],
                            [s.acc for s in samples]))


def chain_arrays(program, slow, fast, *, feedback: str = "link", dt: float,
                 tracking_error: float = 0.5, summer_limit: float | None = None
                 ) -> ChainArrays:
    """The kernel arrays of a chain from its controller objects (their current states).

    Parameters
    ----------
    program : ndarray
        The trajectory program.
    slow : NNController or ComputedTorqueController
        Compiled controllers (``_kernel`` set); computed torque on a slow model with
        ``slow_terms`` (the compiled plant).
    fast : FastHinfController, FastLQRController or NoFastController
    feedback : {'link', 'rotor'}
    dt : float
        Control period [s] (the H∞ weight filter is discretised at it).
    tracking_error : float
        Tracking envelope [rad].
    summer_limit : float or None
        The summer's saturation [N m].

    Raises
    ------
    NotCompilable
        A controller the compiled chain does not cover.
    """
    from flex_fast_hinf.core import FastHinfController, FastLQRController, NoFastController
    from flex_slow_nn.core import ComputedTorqueController, NNController
    from flex_slow_nn.residual import ResidualNNController

    from .kernels_layout import (
        FAST_HINF,
        FAST_LQR,
        FAST_NONE,
        SLOW_CT,
        SLOW_NN,
        SLOW_RESIDUAL,
    )

    if feedback not in ("link", "rotor"):
        raise ValueError(f"feedback: expected 'link' or 'rotor', got {feedback!r}")
    slow_f = np.full(14, np.nan)
    W, V, prev = np.zeros((1, 2)), np.zeros((11, 1)), np.zeros(14)
    V0 = np.zeros((1, 1))
    p_slow = np.zeros(1)
    arm = getattr(getattr(slow, "_terms", None), "_arm", None)
    if isinstance(slow, ResidualNNController) and slow._kernel is not None and arm is not None:
        g = slow.gains
        kind = SLOW_RESIDUAL
        slow_f[2], slow_f[6:10] = g.K_z, (g.Z_M, g.F, g.G, g.kappa)
        slow_f[12], slow_f[13] = g.omega_n, g.rate_mix
        W, V, V0 = _f(slow._W).copy(), _f(slow._V).copy(), _f(slow._V0).copy()
        p_slow = _f(arm.p)
    elif isinstance(slow, NNController) and slow._kernel is not None:
        g = slow.gains
        kind = SLOW_NN
        slow_f[0:2], slow_f[2:4], slow_f[4:6] = slow._K_D, slow._K_z, slow._Lambda
        slow_f[6:10] = (g.Z_M, g.F, g.G, g.kappa)
        W, V = _f(slow._W).copy(), _f(slow._V).copy()
    elif (isinstance(slow, ComputedTorqueController) and slow._kernel is not None
          and getattr(getattr(slow._model, "_arm", None), "p", None) is not None):
        kind = SLOW_CT
        slow_f[10], slow_f[11] = slow.K_p, slow.K_v
        p_slow = _f(slow._model._arm.p)
    else:
        raise NotCompilable(f"slow controller {type(slow).__name__} (not compiled)")
    empty2 = np.zeros((0, 0))
    p_fast, J, ks, Kw_inv = np.zeros(1), np.zeros(2), np.ones(2), np.zeros((2, 2))
    grid, K, L = np.zeros(2), np.zeros((2, 2, 1)), np.zeros((1, 8))
    x_w, Phi, Gam = np.zeros(0), empty2, np.zeros((0, 6))
    if isinstance(fast, NoFastController):
        fkind = FAST_NONE
    elif isinstance(fast, FastHinfController | FastLQRController) and fast._kernel is not None:
        fkind = FAST_HINF if isinstance(fast, FastHinfController) else FAST_LQR
        arm = fast.manifold._arm
        if arm is None:
            raise NotCompilable("fast controller without the compiled design model")
        p_fast, J, ks, Kw_inv = _f(arm.p), _f(fast._J), _f(fast._ks), _f(fast._Kw_inv)
        grid, K, L = _f(fast._grid), _f(fast._K_grid), _f(fast._L_c)
        if fkind == FAST_HINF:
            Phi, Gam = (_f(a) for a in fast._discretise(float(dt)))
            x_w = _f(fast.x_w).copy()
    else:
        raise NotCompilable(f"fast controller {type(fast).__name__} (not compiled)")
    limits = np.array([float(tracking_error),
                       math.inf if not summer_limit else float(summer_limit)])
    arrays = ChainArrays(_f(program), np.array([kind, 0 if feedback == "link" else 1],
                                               dtype=np.int64),
                         slow_f, W, V, V0, prev, p_slow, np.array([fkind], dtype=np.int64), p_fast,
                         J, ks, Kw_inv, grid, K, L, x_w, Phi, Gam, limits, slow, fast)
    arrays.load()
    return arrays


# ---------------------------------------------------------------------------- faults
def fault(code: int, arrays: ChainArrays, x, modes: int, t: float, dt: float, envelope,
          summer, out: np.ndarray):
    """The :class:`~flex_chain.chain.ChainFault` of a kernel fault code, with the text the
    Python chain gives (the reference objects are asked for it: rare, off the hot path)."""
    from flex_plant_sim.types import ArmState
    from flex_slow_nn.core import _read_inputs
    from flex_slow_nn.factory import SensorView
    from flex_trajectory.core import Reference

    from .chain import ChainFault
    from .kernels_layout import (
        F_FAST,
        F_SLOW_INPUT,
        F_SLOW_TORQUE,
        F_SLOW_WEIGHTS,
        F_SUM,
        F_TRACKING,
        OUT,
    )

    state = ArmState.from_vector(x, modes, t)
    ref = Reference._trusted(t, out[OUT["pos"]].copy(), out[OUT["vel"]].copy(),
                             out[OUT["acc"]].copy())
    feedback = "link" if arrays.slow_i[1] == 0 else "rotor"
    if code == F_SLOW_INPUT:
        try:
            _read_inputs(SensorView(state, feedback), ref)
            if not np.isfinite(state.alpha_dot).all():  # the residual set's rotor rate
                from flex_slow_nn.core import _check

                _check(state.alpha_dot, "state.alpha_dot", (2,))
        except ValueError as exc:
            return ChainFault("slow_controller", str(exc))
        return ChainFault("slow_controller", "state not finite")
    if code == F_SLOW_WEIGHTS:
        from flex_slow_nn.residual import ResidualNNController

        if isinstance(arrays.slow, ResidualNNController):
            return ChainFault("slow_controller",
                              "residual NN weight update produced non-finite values")
        return ChainFault("slow_controller", "NN weight update produced non-finite weights")
    if code == F_SLOW_TORQUE:
        try:
            arrays.slow.step(SensorView(state, feedback), ref, dt)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
            return ChainFault("slow_controller", str(exc))
        return ChainFault("slow_controller", "u_bar: not finite")
    if code == F_TRACKING:
        why = envelope.check_tracking(ref.pos - state.theta)
        return ChainFault("slow_controller", f"{why} at t = {t:.3f} s")
    if code == F_FAST:
        try:
            type(arrays.fast)._check(state, out[OUT["u_bar"]].copy(), dt)
        except ValueError as exc:
            return ChainFault("fast_controller", str(exc))
        return ChainFault("fast_controller", "fast controller: non-finite torque or filter "
                          "state")
    if code == F_SUM:
        try:
            summer.step(out[OUT["u_bar"]], out[OUT["u_f"]])
        except ValueError as exc:
            return ChainFault("torque_summer", str(exc))
        return ChainFault("torque_summer", "u: not finite")
    from .kernels_layout import F_ESTIMATE

    if code == F_ESTIMATE:
        return ChainFault("state_estimator", "the state estimate is not finite")
    return ChainFault("trajectory", f"reference not available or not finite at t = {t:.6f} s")


# ---------------------------------------------------------------------------- one period
class CompiledChain:
    """Answer plant states with commands in one compiled call each (the chained loop).

    Same interface as :class:`flex_chain.chain.ControlChain`: :meth:`answer` returns u
    [N m] or raises ``ChainFault``; :attr:`last` is ``(reference, u_bar, u_f, u)`` of the
    newest answer, :attr:`out` the kernel's full outputs (layout
    ``flex_chain.kernels_layout.OUT``).

    Parameters
    ----------
    trajectory : callable
        ``trajectory() -> object`` with ``program()``: the current trajectory (asked every
        period; a new object, e.g. after a parameter change, is read again).
    slow, fast, summer : objects
        The controller objects (as in :class:`ControlChain`; their states are taken at
        construction and written back by :meth:`sync_back`).
    modes : int
        Modes per link of the plant state.
    dt : float
        Control period [s]; ``period_ns`` the same in ns.
    envelope : flex_plant_sim.envelope.Envelope
        Its tracking bound is checked on every state.
    feedback : {'link', 'rotor'}
        What the slow loop closes on.
    """

    def __init__(self, trajectory, slow, fast, summer, modes: int, dt: float, period_ns: int,
                 envelope, feedback: str = "link"):
        self._k = kernels()
        self._trajectory = trajectory
        self._traj_obj = trajectory()
        self.modes, self.dt, self.period_ns = int(modes), float(dt), int(period_ns)
        self.envelope, self.summer = envelope, summer
        self.arrays = chain_arrays(trajectory_program(self._traj_obj), slow, fast,
                                   feedback=feedback, dt=self.dt,
                                   tracking_error=envelope.tracking_error,
                                   summer_limit=getattr(summer, "torque_limit", None))
        self.out = np.full(layout.OUT_SIZE, np.nan)
        self.last = None
        self.origin_ns = 0  # stamp of the motion's start [ns] (as ControlChain's)

    def answer(self, stamp_ns: int, x) -> np.ndarray:
        """The command u [N m] answering the state ``x`` stamped ``stamp_ns``.

        Raises
        ------
        ChainFault
            As :meth:`flex_chain.chain.ControlChain.answer`, with the same texts.
        """
        from flex_trajectory.core import Reference

        tau_ns = int(stamp_ns) - self.origin_ns  # the motion's time: from its start
        k, rest = divmod(tau_ns, self.period_ns)
        t = k * self.dt if rest == 0 else tau_ns * 1e-9
        obj = self._trajectory()
        a = self.arrays
        if obj is not self._traj_obj:
            self._traj_obj = obj
            a.traj = trajectory_program(obj)
        x = np.ascontiguousarray(x, dtype=np.float64)
        out = self.out
        code = self._k.chain_period(k, t, self.dt, x, *a.args(), out)
        if code:
            raise fault(code, a, x, self.modes, t, self.dt, self.envelope, self.summer, out)
        ref = Reference._trusted(t, out[0:2].copy(), out[2:4].copy(), out[4:6].copy())
        u = out[10:12].copy()
        self.last = (ref, out[6:8].copy(), out[8:10].copy(), u)
        return u

    def sync_back(self) -> None:
        """Write the chain's states and last outputs into the controller objects."""
        self.arrays.sync_back(self.out)


# ---------------------------------------------------------------------------- whole runs
def compilable(stack, measure=None) -> str:
    """'' if :func:`run_compiled` covers this stack and measurement, else why not."""
    why = available()
    if why:
        return why
    if getattr(stack.sim, "arm", None) is None:
        return "the plant runs on the numpy backend"
    if measure is not None and not (callable(getattr(measure, "noise", None))
                                    or callable(getattr(measure, "kernel_arrays", None))):
        return "a measurement function without a noise array"
    try:
        chain_arrays(np.zeros(3), stack.slow, stack.fast, feedback=stack.feedback, dt=1e-3)
    except NotCompilable as exc:
        return str(exc)
    return ""


def _estimation_args(estimation, rows: int, x0, nx: int) -> tuple:
    """The trailing arguments of the compiled loops: on estimates (``estimation``, a
    :class:`flex_chain.estimation.Estimation`) its arrays, else empty ones of the same
    types (one compiled signature for both)."""
    if estimation is None:
        z1, z2, z3 = np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1, 1))
        return (False, np.zeros(1, dtype=np.int64), z2, z2, z1, z1, z1, z1, z1, False,
                np.zeros((rows, 0)), z1, z3, z3, z3, z3, z2, z1, np.zeros(nx),
                np.full((rows, nx), np.nan), np.zeros((rows, 0)))
    arrays = estimation.kernel_arrays(rows, x0, np.zeros(2))
    s_arrays, SW, e_arrays, z0 = arrays[:8], arrays[8], arrays[9:16], arrays[16]
    s_arrays = (np.ascontiguousarray(s_arrays[0], dtype=np.int64), *s_arrays[1:])
    return (True, *s_arrays, bool(estimation.has_accel), SW, *e_arrays, z0,
            np.full((rows, nx), np.nan), np.full((rows, SW.shape[1]), np.nan))


def run_compiled(stack, duration: float = 6.0, dt: float = 1e-3, *, measure=None,
                 delay_periods: int = 0, probe_every: int = 0):
    """The offline closed loop of ``stack``, compiled end to end (see
    :func:`flex_chain.closed_loop.run_offline` for the parameters and the result).

    ``measure`` must provide ``noise(rows, nx) -> ndarray`` (the additive noise of each
    period's measurement, as the study's noise model does).

    ``probe_every`` > 0 also keeps the slow network's weights after its step every that
    many periods, in ``meta['probe']``: ``steps`` (k, int array), ``W``, ``V`` (one
    matrix per step), ``seen`` (the measured state the chain answered at each step, nx)
    and ``reference`` (pos, vel, acc of each step, (rows, 6)); the study's network probe
    (:func:`flex_analysis.study.runs.probe_rows`) measures them afterwards.

    Raises
    ------
    NotCompilable
        A stack or measurement this loop does not cover (:func:`compilable` says why).
    """
    from .samples import Samples

    why = compilable(stack, measure)
    if why:
        raise NotCompilable(why)
    K = kernels()
    sim, model = stack.sim, stack.sim.model
    sim.reset(getattr(stack, "x0", None))
    stack.slow.reset()
    stack.fast.reset()
    period_ns = int(round(dt * 1e9))
    n = int(round(duration / dt))
    loop_dt = period_ns * 1e-9
    if sim.substeps < sim.min_substeps(loop_dt):
        raise NotCompilable("too few RK4 substeps for the period (the reference path says so)")
    p = stack.params
    env = stack.envelope
    rows = n + 1
    nx = model.nx
    program = trajectory_program(stack.trajectory, rows, dt)
    arrays = chain_arrays(program, stack.slow, stack.fast, feedback=stack.feedback, dt=dt,
                          tracking_error=env.tracking_error,
                          summer_limit=stack.summer.torque_limit)
    estimating = measure is not None and getattr(measure, "estimates", False)
    noise = (np.zeros((0, nx)) if measure is None or estimating
             else np.ascontiguousarray(measure.noise(rows, nx), dtype=np.float64))
    est = _estimation_args(measure if estimating else None, rows, sim.x, nx)
    stop = env.stop_on_saturation
    env_arr = np.array([env.torque if stop else math.inf, env.theta, env.speed,
                        env.deflection, env.tip_deflection,
                        env.slew_limited_s if stop else math.inf, 0.0])
    X = np.zeros((rows, nx))
    X[0] = sim.x
    UA = np.zeros((rows, 2))
    R = np.full((rows, layout.OUT_SIZE), np.nan)
    EN = np.full(rows, np.nan)
    TIPS = np.full((rows, 4), np.nan)
    plant_limit = math.inf if sim.torque_limit is None else float(sim.torque_limit)
    every = max(0, int(probe_every))
    n_probe = n // every + 1 if every else 0
    PW = np.zeros((n_probe, *arrays.W.shape))
    PV = np.zeros((n_probe, *arrays.V.shape))
    PN = np.zeros(1, dtype=np.int64)
    wall0 = time.perf_counter()
    n_rows, answered, end, code = K.offline_loop(
        n, float(dt), loop_dt, sim.arm.p, int(sim.substeps), plant_limit,
        float(p.torque_max), float(p.torque_rate_max) * loop_dt, env_arr,
        int(delay_periods), noise, *arrays.args(), X, UA, R, EN, TIPS, every, PW, PV, PN,
        *est)
    probe = None
    if every:
        steps = np.arange(int(PN[0])) * every
        seen = X[np.maximum(steps - int(delay_periods), 0)]
        if noise.shape[0]:
            seen = seen + noise[np.maximum(steps - int(delay_periods), 0)]
        probe = dict(steps=steps, W=PW[:PN[0]].copy(), V=PV[:PN[0]].copy(), seen=seen,
                     reference=R[steps, 0:6].copy())
    last = R[answered - 1] if answered else None
    outcome, cause = "finished", ""
    XH = est[-2]
    if end == layout.END_CHAIN:
        k = n_rows - 1
        if estimating:
            fx = XH[k]
        else:
            fx = X[max(k - int(delay_periods), 0)] + (noise[max(k - int(delay_periods), 0)]
                                                      if noise.shape[0] else 0.0)
        exc = fault(code, arrays, fx, model.m, k * dt, float(dt), env, stack.summer, R[k])
        outcome, cause = "diverged", f"{exc.source}: {exc.reason}"
        R[k] = np.nan
    elif end == layout.END_TORQUE:
        outcome, cause = "diverged", env.check_torque(R[n_rows - 1, 10:12])
    elif end == layout.END_SLEW:
        outcome = "diverged"
        cause = (f"torque held by the {p.torque_rate_max:g} N m/s slew-rate limit for "
                 f"{env.slew_limited_s:g} s (the loop is bounded only by the actuator)")
    elif end == layout.END_SIMULATION:
        t_sim = 0.0
        for _ in range(n_rows - 1):
            t_sim += loop_dt
        outcome = "diverged"
        cause = f"simulation: state became non-finite at t = {t_sim + loop_dt:.6f} s"
    elif end == layout.END_STATE:
        outcome = "diverged"
        cause = env.check_state(X[n_rows - 1], model.m, TIPS[n_rows - 1, 2:4])
    sim.x = X[n_rows - 1].copy()
    arrays.sync_back(last)
    wall = time.perf_counter() - wall0
    R = R[:n_rows]
    nan_norms = R[:, 14:17]
    return Samples(
        t=np.array([i * dt for i in range(n_rows)]),
        stamps_ns=np.arange(n_rows, dtype=np.int64) * period_ns, x=X[:n_rows].copy(),
        theta_d=R[:, 0:2].copy(), theta_d_dot=R[:, 2:4].copy(), u_bar=R[:, 6:8].copy(),
        u_f=R[:, 8:10].copy(), u=R[:, 10:12].copy(), u_applied=UA[:n_rows].copy(),
        e_f=R[:, 12:14].copy(), z_norm=nan_norms[:, 0].copy(),
        w_norm=nan_norms[:, 1].copy(), v_norm=nan_norms[:, 2].copy(),
        f_hat=R[:, 17:19].copy(), tip=TIPS[:n_rows, 0:2].copy(),
        tip_deflection=TIPS[:n_rows, 2:4].copy(), energy=EN[:n_rows].copy(),
        x_hat=XH[:n_rows].copy() if estimating else None,
        modes=model.m, outcome=outcome, cause=cause, t_event_s=(n_rows - 1) * loop_dt,
        meta={"source": "offline", "controller": stack.controller, "gains": stack.gains,
              "feedback": stack.feedback, "wall_s": wall, "engine": "compiled",
              "rtf": (n_rows * dt / wall) if wall > 0 else math.nan}
        | ({"probe": probe} if probe is not None else {}))
