"""Offline (no-ROS) closed loop: plant + trajectory + slow + fast + sum at the control period.

It builds the very objects the ROS nodes wrap (:func:`build_stack`) and runs them through
the plant's own loop (:class:`flex_plant_sim.loop.PlantLoop`, lockstep: motor limits,
envelope, outcome) and the control chain (:class:`flex_chain.chain.ControlChain`), in the
order the lockstep stack runs them: the plant state at t_k and the reference at t_k give
ū_k, then u_f,k, then u_k = ū_k + u_f,k, which the plant holds over [t_k, t_k+1).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time

import numpy as np

from flex_fast_hinf.core import make_fast_controller
from flex_msgs_util.errors import check_choice
from flex_msgs_util.names import CONTROLLERS, GAIN_SETS
from flex_msgs_util.summer import TorqueSummer
from flex_plant_sim.envelope import Envelope
from flex_plant_sim.loop import LoopConfig, PlantLoop
from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sim import Simulator
from flex_plant_sim.types import ArmState
from flex_slow_nn.factory import SensorView, make_slow_controller
from flex_trajectory.core import QuinticTrajectory, Reference

from .chain import ChainFault, ControlChain
from .samples import Samples

__all__ = ["ENGINES", "Stack", "build_stack", "loop_spectral_radius", "run_offline"]


@dataclasses.dataclass
class Stack:
    """The objects of one experiment (what the nodes hold)."""

    params: ArmParams
    sim: Simulator
    trajectory: QuinticTrajectory
    slow: object
    fast: object
    summer: TorqueSummer
    controller: str
    gains: str
    feedback: str = "link"
    envelope: Envelope = dataclasses.field(default_factory=Envelope)
    #: The controllers on estimates (sensors + estimator), None: on the true state.
    estimation: object = None
    #: The plant's initial state (None: at rest at zero).
    x0: np.ndarray | None = None


def build_stack(controller: str = "snhc", gains: str = "tuned", params: ArmParams | None = None,
                design_params: ArmParams | None = None, substeps: int = 4, *,
                slow: str | None = None, fast: str | None = None, feedback: str = "link",
                tracking_error_max: float = 0.5, stop_on_saturation: bool = True,
                slow_options: dict | None = None, trajectory=None, sensors=None,
                allow_unobservable: bool = False, theta0=None, dt: float = 1e-3) -> Stack:
    """Build plant, trajectory, slow and fast controllers and the summer.

    Parameters
    ----------
    controller : {'snhc', 'sclc'}
        SNHC = NN + H∞; SCLC = computed torque + LQR (overridden part by part by ``slow``
        and ``fast``).
    gains : {'paper', 'tuned'}
        Parameter set of the controllers.
    params : ArmParams
        The plant's parameters (default Table I).
    design_params : ArmParams
        What the controllers believe (default: ``params`` with nominal values; the
        robustness sweep perturbs the plant only).
    substeps : int
        RK4 substeps per control period.
    slow, fast : str, optional
        Slow ('nn', 'computed_torque', 'pd') and fast ('hinf', 'lqr', 'none') parts, for
        the ablations.
    feedback : {'link', 'rotor'}
        What the slow loop closes on.
    tracking_error_max : float
        Tracking envelope [rad].
    stop_on_saturation : bool
        A command beyond the motor limit ends the run (default) or is only saturated.
    slow_options : dict, optional
        Passed to the slow controller (e.g. a seed of random initial NN weights).
    trajectory : QuinticTrajectory, optional
        Default the paper's scenario (from ``theta0``).
    sensors : path or SensorConfig, optional
        Run the controllers on estimates: the plant's sensors of this sensor file and the
        state estimator on the design model (:class:`flex_chain.estimation.Estimation`;
        ``allow_unobservable`` as the estimator's). ``dt`` is the period it is designed
        for (the runs' control period).
    theta0 : sequence of float, optional
        The plant's initial link angles [rad], at rest (default [0, 0]); the paper's motion
        starts there.
    """
    check_choice("controller", controller, tuple(CONTROLLERS))
    check_choice("gains", gains, GAIN_SETS)
    params = params if params is not None else ArmParams()
    design = design_params if design_params is not None else params
    design = dataclasses.replace(design, modes=params.modes)
    sim = Simulator(ArmModel(params), substeps=substeps)
    x0 = None
    if theta0 is not None:
        x0 = np.zeros(sim.model.nx)
        x0[sim.model.slices["theta"]] = theta0
        x0[sim.model.slices["alpha"]] = theta0  # at rest, δ = 0
    paper = QuinticTrajectory.paper_scenario()
    traj = trajectory if trajectory is not None else (
        paper if theta0 is None else QuinticTrajectory(theta0, paper.thetaf, paper.duration))
    slow_kind = slow or CONTROLLERS[controller][0]
    fast_kind = fast or CONTROLLERS[controller][1]
    slow_c = make_slow_controller(slow_kind, gains, design, **(slow_options or {}))
    fast_c = make_fast_controller(fast_kind, gains, design)
    env = Envelope.from_params(params, tracking_error_max, stop_on_saturation)
    estimation = None
    if sensors is not None:
        from .estimation import Estimation

        estimation = Estimation(sim.model, ArmModel(design), sensors, dt,
                                allow_unobservable=allow_unobservable)
        if trajectory is None:
            # As every deployment's trajectory (it holds the posture it measures): the
            # motion starts at the first estimate's link angles, not the true ones.
            start = x0 if x0 is not None else np.zeros(sim.model.nx)
            first = estimation.first_estimate(start, np.zeros(2))
            traj = QuinticTrajectory(first[0:2], paper.thetaf, paper.duration)
    return Stack(params, sim, traj, slow_c, fast_c, TorqueSummer(None), controller, gains,
                 feedback, env, estimation, x0)


class _Recorder:
    """The PlantLoop sink of the offline run: keeps the newest state to answer."""

    def __init__(self):
        self.pending = None
        self.rows = {k: [] for k in ("t", "stamps_ns", "x", "u_applied")}

    def publish_state(self, k, stamp_ns, x, u_applied, resend):
        self.pending = (k, stamp_ns, x.copy())
        self.rows["t"].append(None)
        self.rows["stamps_ns"].append(stamp_ns)
        self.rows["x"].append(x.copy())
        self.rows["u_applied"].append(u_applied.copy())

    def finished(self, outcome, cause):
        pass

    def log(self, level, text):
        pass


#: Engines of :func:`run_offline`.
ENGINES = ("auto", "compiled", "reference")


def run_offline(stack: Stack, duration: float = 6.0, dt: float = 1e-3, *,
                measure=None, delay_periods: int = 0, engine: str = "auto") -> Samples:
    """Run the closed loop and record every signal.

    The run ends early, recorded with its time and cause (``Samples.outcome`` 'diverged'),
    when it leaves the stack's envelope (tracking error, motor limit, hardware limits,
    non-finite values) or a core fails.

    Parameters
    ----------
    stack : Stack
    duration : float
        Sim time [s].
    dt : float
        Control period [s].
    measure : callable, optional
        ``measure(x, k) -> x_measured``: what the controllers see of the state ``x`` of
        period ``k`` (e.g. sensor noise); default the exact state. An object that also has
        ``noise(rows, nx) -> ndarray`` (additive noise, one row per period, the values
        ``measure`` adds) runs compiled. A :class:`flex_chain.estimation.Estimation`
        (``build_stack(sensors=...)`` makes one) runs the controllers on estimates: its
        ``measure(x, k, u_applied)`` reads the sensors and steps the estimator (compiled
        too); ``Samples.x_hat`` then holds the estimates.
    delay_periods : int
        The controllers answer state k from the measurement of state k - delay (held at
        state 0 at the start): a measurement delay of that many periods.
    engine : {'auto', 'compiled', 'reference'}
        'compiled': the whole loop in one compiled call
        (:func:`flex_chain.compiled.run_compiled`: plant, chain, the lockstep rules
        of PlantLoop, every row recorded into arrays); 'reference': this module's Python
        loop through :class:`PlantLoop` and :class:`ControlChain` (the reference the tests
        hold the compiled loop to); 'auto' (default): compiled when it covers the stack
        (numba works, known controllers, a measurement with a noise array), else the
        reference. ``meta['engine']`` says which ran.

    Returns
    -------
    Samples
    """
    check_choice("engine", engine, ENGINES)
    if measure is None:
        measure = stack.estimation
    if engine != "reference":
        from .compiled import NotCompilable, compilable, run_compiled

        why = compilable(stack, measure)
        if not why:
            try:
                return run_compiled(stack, duration, dt, measure=measure,
                                    delay_periods=delay_periods)
            except NotCompilable as exc:
                why = str(exc)
        if engine == "compiled":
            raise ValueError(f"engine: 'compiled' does not cover this run ({why})")
    sim, model = stack.sim, stack.sim.model
    sim.reset(stack.x0)
    stack.slow.reset()
    stack.fast.reset()
    period_ns = int(round(dt * 1e9))
    n = int(round(duration / dt))
    p = stack.params
    rec = _Recorder()
    loop = PlantLoop(sim, LoopConfig(mode="lockstep", period_ns=period_ns, steps=n,
                                     stall_timeout_ns=0, torque_max=p.torque_max,
                                     torque_rate_max=p.torque_rate_max,
                                     envelope=stack.envelope), rec)
    slow_rows = {k: [] for k in ("theta_d", "theta_d_dot", "u_bar", "u_f", "u", "e_f",
                                 "z_norm", "w_norm", "v_norm", "f_hat")}
    nan2 = np.full(2, np.nan)

    def slow_step(_stamp, state, ref):
        return stack.slow.step(SensorView(state, stack.feedback), ref, dt)

    chain = ControlChain(
        lambda _stamp, t: stack.trajectory.sample(t), slow_step,
        lambda _stamp, state, u_bar: stack.fast.step(state, u_bar, dt),
        lambda _stamp, u_bar, u_f: stack.summer.step(u_bar, u_f),
        model.m, dt, period_ns, stack.envelope)
    seen = collections.deque(maxlen=int(delay_periods) + 1)
    estimating = measure is not None and getattr(measure, "estimates", False)
    x_hat = []
    if estimating:
        measure.start(n + 1)
    wall0 = time.perf_counter()
    loop.start(0)
    while loop.running:
        k, stamp, x = rec.pending
        if estimating:  # the sensors read the state, with the torque of the period before
            try:
                est = np.asarray(measure(x, k, rec.rows["u_applied"][-1]), float)
            except ValueError as exc:
                loop.on_fault(f"the state estimate is not finite ({exc})",
                              "state_estimator", stamp)
                break
            x_hat.append(est)
            seen.append(est)
        else:
            seen.append(x if measure is None else np.asarray(measure(x, k), float))
        try:
            u = chain.answer(stamp, seen[0])
        except ChainFault as exc:
            loop.on_fault(exc.reason, exc.source, stamp)
            break
        ref, u_bar, u_f, _ = chain.last
        c = stack.slow
        for key, v in (("theta_d", ref.pos), ("theta_d_dot", ref.vel), ("u_bar", u_bar),
                       ("u_f", u_f), ("u", u),
                       ("e_f", np.asarray(getattr(c, "e_f", nan2), float)),
                       ("z_norm", float(getattr(c, "z_norm", math.nan))),
                       ("w_norm", float(getattr(c, "w_norm", math.nan))),
                       ("v_norm", float(getattr(c, "v_norm", math.nan))),
                       ("f_hat", np.asarray(getattr(c, "f_hat", nan2), float))):
            slow_rows[key].append(v)
        loop.on_command(stamp, u, stamp)
    wall = time.perf_counter() - wall0
    rows = dict(rec.rows)
    n_rows = len(rows["stamps_ns"])
    rows["t"] = [i * dt for i in range(n_rows)]
    for key, values in slow_rows.items():
        # The last published state may have no answer (the run ended on it).
        fill = math.nan if key in ("z_norm", "w_norm", "v_norm") else nan2
        rows[key] = values + [fill] * (n_rows - len(values))
    if estimating:
        rows["x_hat"] = x_hat + [np.full(model.nx, np.nan)] * (n_rows - len(x_hat))
    s = loop.summary()
    return Samples.from_rows(
        rows, model.m, model=model, outcome=s["outcome"] if loop.ended else "stopped",
        cause=s["cause"], t_event_s=s["t_event_s"],
        meta={"source": "offline", "controller": stack.controller, "gains": stack.gains,
              "feedback": stack.feedback, "wall_s": wall, "engine": "reference",
              "rtf": n_rows * dt / wall if wall > 0 else math.nan})


def loop_spectral_radius(stack: Stack, theta2: float, dt: float = 1e-3, eps: float = 1e-7):
    """Linearise the sampled-data composite loop about rest at θ = [0, θ2].

    The one-period map (slow step, fast step, sum, plant step with ZOH) on the plant state
    and the fast controller's own states (the H∞ weight filters, ``fast.x_w``, when it has
    them) is differentiated by central differences. The slow controller sees the stack's
    ``feedback`` (link θ or rotor α, as in the runs). The NN weights stay at zero (its
    PD + robust term: the weights adapt on the slow time scale). A spectral radius below 1
    means the loop is locally stable at that posture.

    Returns
    -------
    radius : float
        Largest eigenvalue modulus of the one-period map.
    frequency : float
        Its angular frequency [rad/s] (|arg λ| / dt).
    growth : float
        Its growth rate ln|λ| / dt [1/s] (negative: decaying).
    """
    sim, fast = stack.sim, stack.fast
    model = sim.model
    n_c = len(getattr(fast, "x_w", ()))
    x0 = np.zeros(model.nx + n_c)
    x0[1] = theta2
    x0[model.slices["alpha"]] = x0[model.slices["theta"]]
    ref = Reference(t=0.0, pos=x0[:2].copy(), vel=np.zeros(2), acc=np.zeros(2))

    def one_period(z):
        stack.slow.reset()
        fast.reset()
        x = z[: model.nx]
        if n_c:
            fast.x_w = z[model.nx :].copy()
        state = ArmState.from_vector(x, model.m)
        u_bar = stack.slow.step(SensorView(state, stack.feedback), ref, dt)
        u = stack.summer.step(u_bar, fast.step(state, u_bar, dt))
        sim.reset(x)
        x_next = sim.step(u, dt)
        return np.concatenate([x_next, fast.x_w]) if n_c else x_next

    n = len(x0)
    J = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        J[:, i] = (one_period(x0 + e) - one_period(x0 - e)) / (2 * eps)
    stack.slow.reset()
    fast.reset()
    sim.reset()
    lam = np.linalg.eigvals(J)
    top = lam[np.argmax(np.abs(lam))]
    return float(abs(top)), float(abs(np.angle(top)) / dt), float(np.log(abs(top)) / dt)
