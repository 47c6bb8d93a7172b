"""The jobs of the study: one closed-loop run (:func:`run_case`, a job function that never
raises), the analyses of :mod:`flex_analysis.study.linear` run as jobs beside the runs
(:func:`_run_any` is the job function of both), and :func:`_run_pool`, which hands them to
the job runner (:mod:`flex_analysis.jobs`: longest first, progress on stderr, cached)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from flex_plant_sim.params import ArmParams

from ..compare import to_jsonable
from ..metrics import T_D, _decay_rate, _rms, envelope_decay, metrics
from .configs import Config, make_stack
from .linear import (
    _config_poles,
    _design_summary,
    integral_action,
    mapping_check,
    sensor_curves,
    sensor_margins,
    set_margins,
)
from .trajectories import QuinticReference, RepeatedTrajectory

__all__ = ["run_case"]


# ==========================================================================================
# one run (a job function; never raises)
# ==========================================================================================
class NoiseMeasure:
    """What the controllers see of a state: the state plus white noise of σ per state group
    (rad, rad/s, modal units), one draw per period from a seeded generator.

    ``measure(x, k)`` adds the next draw (the reference loop calls it once per period, in
    order); :meth:`noise` gives the same draws at once (the compiled loop adds row k to the
    state of period k): ``Generator.standard_normal`` fills a (rows, nx) array with the very
    numbers that rows successive calls of size nx return.
    """

    def __init__(self, spec: dict, modes: int):
        from flex_plant_sim.types import state_slices

        self.seed = int(spec.get("seed", 0))
        self._rng = np.random.default_rng(self.seed)
        sl = state_slices(modes)
        self.sigma = np.zeros(8 + 4 * modes)
        for group, key in (("theta", "angle"), ("alpha", "angle"), ("theta_dot", "rate"),
                           ("alpha_dot", "rate"), ("q", "modal"), ("q_dot", "modal_rate")):
            self.sigma[sl[group]] = float(spec.get(key, 0.0))

    def __call__(self, x, k):
        return x + self.sigma * self._rng.standard_normal(x.shape)

    def noise(self, rows: int, nx: int) -> np.ndarray:
        """The additive noise of periods 0..rows-1, shape (rows, nx) (a fresh generator)."""
        rng = np.random.default_rng(self.seed)
        return self.sigma * rng.standard_normal((rows, nx))


def _noise_measure(spec: dict, modes: int) -> NoiseMeasure:
    """The measurement of a noise scenario (see :class:`NoiseMeasure`)."""
    return NoiseMeasure(spec, modes)


class _Delayed:
    """A reference ``tau`` [s] late: with ``delay_periods`` = tau/dt the controllers answer
    state k from state k − d and the reference of stamp k − d, as a stack whose commands
    arrive d periods late (the reference answers each state at its own stamp)."""

    def __init__(self, trajectory, tau: float):
        self.trajectory, self.tau = trajectory, float(tau)

    def sample(self, t):
        r = self.trajectory.sample(max(float(t) - self.tau, 0.0))
        r.t = float(t)
        return r


class _Probe:
    """The slow controller with a probe: every ``every`` steps the network's ‖Ŵ‖_F,
    ‖V̂ − V̂(0)‖_F, the spread max − min of its hidden units at the input it saw, and the
    velocity gain it adds to the loop, max |∂f̂_i/∂ė_j| [N m s/rad] (0 for the residual set,
    whose input holds no error). Everything else is the wrapped controller's.

    The reference the compiled probe (:func:`probe_rows`) is held to: a run through the
    Python loop with this wrapper gives the same rows.
    """

    def __init__(self, slow, every: int):
        self._slow, self.every = slow, max(1, int(every))
        self.k, self.rows = 0, []

    def __getattr__(self, name):
        return getattr(self._slow, name)

    def reset(self):
        self._slow.reset()
        self.k, self.rows = 0, []

    def step(self, state, reference, dt):
        u = self._slow.step(state, reference, dt)
        if self.k % self.every == 0:
            c = self._slow
            W, V = (c._W, c._V) if hasattr(c, "_W") else (None, None)
            self.rows.append((self.k * dt, *_probe_measure(
                c, W, V, c.w_norm if W is not None else math.nan, state.theta,
                state.theta_dot, reference.pos, reference.vel, reference.acc)))
        self.k += 1
        return u


def _probe_measure(c, W, V, w_norm, theta, theta_dot, pos, vel, acc):
    """(‖Ŵ‖_F, ‖V̂ − V̂(0)‖_F, hidden spread, velocity gain) of the slow controller ``c``
    with weights ``W``, ``V`` at the sensor view (θ, θ̇) and reference (pos, vel, acc);
    NaN for a controller without a network."""
    from flex_slow_nn.core import NNController, nn_input
    from flex_slow_nn.residual import ResidualNNController, residual_input

    if isinstance(c, ResidualNNController):
        x = residual_input(vel, acc)
        s = np.tanh(V.T @ x)
        return w_norm, float(np.linalg.norm(V - c._V0)), float(s.max() - s.min()), 0.0
    if isinstance(c, NNController):
        e, e_dot = pos - theta, vel - theta_dot
        x = nn_input(e, e_dot, pos if c.gains.inputs == "paper" else 0.0 * pos, vel, acc)
        s = 1.0 / (1.0 + np.exp(-(V.T @ x)))
        jac = W[1:].T @ ((s * (1.0 - s))[:, None] * V.T)  # ∂f̂/∂x, (2, 11)
        return (w_norm, float(np.linalg.norm(V - c._V0)), float(s.max() - s.min()),
                float(np.abs(jac[:, 3:5]).max()))
    return math.nan, math.nan, math.nan, math.nan


def probe_rows(samples, slow, feedback: str, dt: float) -> list[tuple]:
    """The rows of :class:`_Probe` from a compiled run with ``probe_every``
    (``samples.meta['probe']``, :func:`flex_chain.compiled.run_compiled`): the same
    measures of the weights the loop kept, at the state and reference it answered."""
    from flex_plant_sim.types import state_slices

    pr = samples.meta["probe"]
    sl = state_slices(samples.modes)
    ang, rate = (("theta", "theta_dot") if feedback == "link" else ("alpha", "alpha_dot"))
    rows = []
    for i, k in enumerate(pr["steps"]):
        x, r = pr["seen"][i], pr["reference"][i]
        w_norm = float(samples.w_norm[k]) if k < len(samples.w_norm) else math.nan
        rows.append((int(k) * dt, *_probe_measure(
            slow, pr["W"][i], pr["V"][i], w_norm, x[sl[ang]], x[sl[rate]], r[0:2], r[2:4],
            r[4:6])))
    return rows


def _downsample(samples, every: int, fields):
    out = {"t": np.asarray(samples.t)[::every]}
    for f in fields:
        if f == "e":
            out["e"] = (np.asarray(samples.theta_d) - np.asarray(samples.x)[:, :2])[::every]
        else:
            out[f] = np.asarray(samples[f])[::every]
    return out


def run_case(job: dict) -> dict:
    """Build and run one closed loop of the study; return its metrics (never raises).

    ``job`` keys: ``config`` (Config fields as a dict), ``seed``, ``duration`` [s],
    ``params``, ``design_params`` (ArmParams dicts or None), ``trajectory``
    (None or ``{"repeat": n, "t_move": s, "t_hold": s}``), ``noise`` (spec dict or None),
    ``delay_periods``, ``command_delay`` (periods: the controllers answer state k from
    state k − d AND the reference of stamp k − d, a late command; the metrics use the
    reference of stamp k), ``stop_on_saturation``, ``slow_options``, ``series`` (list of
    Samples fields to return downsampled, plus 'e'), ``every`` (downsampling step),
    ``trials`` (return per-trial metrics), ``probe`` (steps between the network probes of
    :class:`_Probe`, returned as ``probe`` rows (t, ‖Ŵ‖, ‖V̂ − V̂(0)‖, spread, velocity
    gain)), ``segment`` (decay segment [s]).
    """
    from flex_chain.closed_loop import run_offline
    from flex_chain.compiled import NotCompilable, run_compiled

    t0 = time.perf_counter()
    res = dict(job=_job_key(job), error=None, metrics=None, wall_s=math.nan)
    try:
        config = Config(**job["config"])
        params = ArmParams(**job["params"]) if job.get("params") else ArmParams()
        design = ArmParams(**job["design_params"]) if job.get("design_params") else None
        traj_spec = job.get("trajectory")
        traj = None
        if traj_spec:
            traj = RepeatedTrajectory(traj_spec["repeat"], traj_spec.get("t_move", T_D),
                                      traj_spec.get("t_hold", 1.0),
                                      thetaf=traj_spec.get("thetaf", (math.pi / 2,
                                                                      math.pi / 6)))
        cmd = int(job.get("command_delay", 0))
        if cmd and traj is not None:
            raise ValueError("command_delay with a trajectory spec is not supported")
        late = _Delayed(QuinticReference(), cmd * config.dt) if cmd else traj
        stack = make_stack(config, job.get("seed"), params, design, late,
                           stop_on_saturation=job.get("stop_on_saturation", True),
                           slow_options=job.get("slow_options"))
        measure = (_noise_measure(job["noise"], params.modes) if job.get("noise") else None)
        delay = cmd or int(job.get("delay_periods", 0))
        probe = int(job.get("probe") or 0)
        samples = None
        if probe:  # the network probed in the compiled loop (it says when it cannot)
            try:
                samples = run_compiled(stack, job["duration"], config.dt, measure=measure,
                                       delay_periods=delay, probe_every=probe)
                res["probe"] = [list(r) for r in probe_rows(samples, stack.slow,
                                                            stack.feedback, config.dt)]
            except NotCompilable:  # the reference loop with the wrapper
                stack.slow = _Probe(stack.slow, probe)
        if samples is None:
            samples = run_offline(stack, job["duration"], config.dt, measure=measure,
                                  delay_periods=delay)
            if probe:
                res["probe"] = [list(r) for r in stack.slow.rows]
        if cmd:  # the error of the arm against the reference of its own time
            ref = QuinticReference()
            rows = [ref.sample(t) for t in np.asarray(samples.t)]
            samples = dataclasses.replace(samples, theta_d=np.array([r.pos for r in rows]),
                                          theta_d_dot=np.array([r.vel for r in rows]))
        t_d = traj.t_move if traj is not None else T_D
        res["metrics"] = metrics(samples, t_d, segment=job.get("segment", 2.0),
                                 params=design, limits=params)
        if job.get("decay_compare"):
            res["decay_compare"] = _decay_compare(samples)
        if traj is not None and job.get("trials"):
            res["trials"] = _trial_metrics(samples, traj)
        if samples.estimated:
            res["estimate"] = estimate_errors(samples)
        fields = job.get("series") or ()
        if fields:
            res["series"] = _downsample(samples, int(job.get("every", 10)), fields)
        res["outcome"] = samples.outcome
        res["cause"] = samples.cause
        res["t_event_s"] = samples.t_event_s
    except Exception as exc:  # noqa: BLE001 - reported in the study, never raised
        res["error"] = f"{type(exc).__name__}: {exc}"
    res["wall_s"] = time.perf_counter() - t0
    return res


def estimate_errors(samples) -> dict:
    """How far the estimate the controllers answered was from the true state, over the run
    (rows where both are finite): per state group the RMS error, the RMS of the truth and
    their ratio (``q``: every modal coordinate; ``q_ij`` each), and the tip deflection
    v_i(l) of the estimate against the true one."""
    from flex_plant_sim.types import state_slices

    x, xh = np.asarray(samples.x), np.asarray(samples.x_hat)
    ok = np.isfinite(x).all(axis=1) & np.isfinite(xh).all(axis=1)
    out: dict = dict(rows=int(ok.sum()))
    if not ok.any():
        return out
    x, xh = x[ok], xh[ok]
    sl = state_slices(samples.modes)

    def row(truth, est):
        err = float(np.sqrt(np.mean((est - truth) ** 2)))
        ref = float(np.sqrt(np.mean(truth ** 2)))
        return dict(rms_error=err, rms=ref, ratio=err / ref if ref > 0 else math.nan)

    for group in ("theta", "alpha", "q", "theta_dot", "alpha_dot", "q_dot"):
        out[group] = row(x[:, sl[group]], xh[:, sl[group]])
    m = samples.modes
    for i in range(2):
        for j in range(m):
            c = sl["q"].start + i * m + j
            out[f"q{i + 1}{j + 1}"] = row(x[:, c], xh[:, c])
    return out


def _decay_compare(samples) -> dict:
    """The old half-window decay rate over 4-6 s and 4-12 s beside the envelope fit."""
    t = np.asarray(samples.t)
    e = np.asarray(samples.theta_d) - np.asarray(samples.x)[:, :2]
    out = {}
    for i in range(2):
        j = i + 1
        for t_end in (6.0, 12.0):
            sel = t <= t_end + 1e-9
            if t[-1] >= t_end - 1e-9:
                out[f"e{j}_half_window_4_{t_end:.0f}_per_s"] = _decay_rate(t[sel], e[sel, i],
                                                                          T_D)
        out[f"e{j}_envelope_4_end_per_s"] = envelope_decay(t, e[:, i], T_D)["rate_per_s"]
    return out


def _job_key(job):
    c = job["config"]
    bits = [c["name"]]
    if job.get("seed") is not None:
        bits.append(f"seed{job['seed']}")
    if job.get("tag"):
        bits.append(str(job["tag"]))
    return "/".join(bits)


def _trial_metrics(samples, traj: RepeatedTrajectory) -> list[dict]:
    """Per trial: RMS e_i over the trial, RMS e_i over its two holds, max ‖Ẑ‖, share f̂."""
    t = np.asarray(samples.t)
    e = np.asarray(samples.theta_d) - np.asarray(samples.x)[:, :2]
    rows = []
    half = traj.t_move + traj.t_hold
    finite = np.isfinite(e).all(axis=1)
    for k, (a, b) in enumerate(traj.trial_windows()):
        sel = (t >= a) & (t < b) & finite
        hold = sel & ((((t - a) >= traj.t_move) & ((t - a) < half))
                      | ((t - a) >= half + traj.t_move))
        if np.count_nonzero(sel) < 2:
            break
        row = dict(trial=k + 1, complete=bool(t[-1] >= b - 2 * (t[1] - t[0])))
        for i in range(2):
            row[f"e{i + 1}_rms_rad"] = _rms(t[sel], e[sel, i])
            row[f"e{i + 1}_rms_hold_rad"] = (_rms(t[hold], e[hold, i])
                                             if np.count_nonzero(hold) > 1 else math.nan)
        for key in ("w_norm", "v_norm"):
            arr = np.asarray(samples[key])[sel]
            row[f"{key}_end"] = float(arr[np.isfinite(arr)][-1]) if np.isfinite(arr).any() \
                else math.nan
        fh, ub = np.asarray(samples.f_hat)[sel], np.asarray(samples.u_bar)[sel]
        ok = np.isfinite(fh).all(axis=1) & np.isfinite(ub).all(axis=1)
        if ok.sum() > 1:
            row["fhat_share"] = float(np.sqrt(np.mean(fh[ok] ** 2) / np.mean(ub[ok] ** 2)))
        else:
            row["fhat_share"] = math.nan
        rows.append(row)
    return rows


def _job(config: Config, duration: float, **kw) -> dict:
    job = dict(config=dataclasses.asdict(config), duration=float(duration))
    job.update(kw)
    for k in ("params", "design_params"):
        if isinstance(job.get(k), ArmParams):
            job[k] = job[k].to_dict()
    return job


# ==========================================================================================
# the job function of the study (runs and analyses) and the runner
# ==========================================================================================
_ANALYSES = {"sensor_margins": sensor_margins, "sensor_curves": sensor_curves,
             "mapping_check": mapping_check, "design": _design_summary,
             "config_poles": _config_poles, "set_margins": set_margins,
             "integral_action": integral_action}


def _analysis_job(name: str, tag: str, **kwargs) -> dict:
    return dict(analysis=name, kwargs=kwargs, tag=tag)


def _run_any(job: dict) -> dict:
    if "analysis" not in job:
        return run_case(job)
    t0 = time.perf_counter()
    res = dict(job=f"analysis/{job['tag']}", error=None, value=None)
    try:
        res["value"] = to_jsonable(_ANALYSES[job["analysis"]](**job["kwargs"]))
    except Exception as exc:  # noqa: BLE001 - reported
        res["error"] = f"{type(exc).__name__}: {exc}"
    res["wall_s"] = time.perf_counter() - t0
    res["outcome"] = "done"
    return res


def _run_pool(jobs_spec: list[dict], jobs: int, progress: bool, label: str,
              runner=None) -> list[dict]:
    """Run each job (a run or an analysis) through the job runner (:mod:`flex_analysis.jobs`:
    ``runner``, or a local pool of ``jobs`` processes); results in input order, submitted
    longest first (their ``cost``)."""
    from ..jobs import run_jobs

    return run_jobs(_run_any, jobs_spec, runner=runner, workers=jobs, label=label,
                    progress=progress, name=lambda job, res: _note(res), failure=_failure)


def _job_name(job) -> str:
    return f"analysis/{job['tag']}" if "analysis" in job else _job_key(job)


def _failure(job, text) -> dict:
    """The result of a job that could not run (its worker lost for good, other code)."""
    return dict(job=_job_name(job), error=text, metrics=None, value=None, outcome="error",
                wall_s=math.nan)


def _note(res):
    if res["error"]:
        return f"{res['job']} FAILED"
    out = res.get("outcome", "")
    return f"{res['job']} {out} ({res['wall_s']:.0f} s)"
