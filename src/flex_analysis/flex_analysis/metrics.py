"""The numbers of one closed-loop run (:func:`metrics`) and what they are built from: RMS,
peaks and settling, the envelope decay fit (:func:`envelope_decay`) and the quasi-steady
manifold of the nominal model (:func:`manifold_series`).

Everything here works on a *samples* dict: the output of
:func:`flex_chain.closed_loop.run_offline` or of a recording converted with
:func:`flex_analysis.recording.bag_to_samples`. Required keys: ``t`` [s] (N,), ``x``
(N, 8 + 4m) plant states in the layout ``[θ (2), q (2m), α (2), θ̇ (2), q̇ (2m), α̇ (2)]``,
``theta_d`` [rad] (N, 2), ``u`` [N m] (N, 2), ``tip_deflection`` [m] (N, 2). Optional:
``modes`` (else inferred from the width of ``x``), ``diverged`` (else False), ``u_bar``,
``u_f``, ``e_f``, ``z_norm``, ``energy``, ``theta_d_dot``.

The claims decided on these numbers are in :mod:`flex_analysis.claims`, the figures in
:mod:`flex_analysis.figures`; :mod:`flex_analysis.compare` re-exports all three.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flex_plant_sim.params import ArmParams

__all__ = [
    "DECAY_MIN_SEGMENTS",
    "DECAY_SEGMENT",
    "T_D",
    "UNITS",
    "envelope_decay",
    "estimate_metrics",
    "manifold_series",
    "metrics",
]


#: End of the quintic motion [s] (paper Section IV).
T_D = 4.0


#: Unit of each metric, by the suffix of its key.
UNITS = {
    "_rad": "rad",
    "_m": "m",
    "_Nm": "N m",
    "_sqrtkg_m": "kg^0.5 m (mass-normalised modal coordinate)",
    "_s": "s",
    "_per_s": "1/s",
}


_Q_UNIT = "sqrtkg_m"


# ------------------------------------------------------------------------------------------
# samples
# ------------------------------------------------------------------------------------------
def _mode_count(samples) -> int:
    x = np.asarray(samples["x"], float)
    if x.ndim != 2:
        raise ValueError(f"samples['x']: expected shape (N, 8 + 4m), got {x.shape}")
    width = x.shape[1]
    if "modes" in samples and samples["modes"] is not None:
        m = int(samples["modes"])
        if width != 8 + 4 * m:
            raise ValueError(f"samples['x'] has {width} columns, expected {8 + 4 * m} for "
                             f"modes = {m}")
        return m
    if (width - 8) % 4 or width < 12:
        raise ValueError(f"samples['x'] has {width} columns: not 8 + 4m for any m >= 1")
    return (width - 8) // 4


def _signals(samples) -> dict:
    """Physical signals of one run: t, θ, θd, e = θd − θ, δ, q (N, 2, m), v, u."""
    for key in ("t", "x", "theta_d", "u", "tip_deflection"):
        if key not in samples:
            raise KeyError(f"samples: missing required key {key!r}")
    m = _mode_count(samples)
    t = np.asarray(samples["t"], float).ravel()
    x = np.asarray(samples["x"], float)
    n = len(t)
    for key in ("x", "theta_d", "u", "tip_deflection"):
        if len(samples[key]) != n:
            raise ValueError(f"samples[{key!r}] has {len(samples[key])} rows, t has {n}")
    theta = x[:, :2]
    q = x[:, 2:2 + 2 * m].reshape(n, 2, m)
    alpha = x[:, 2 + 2 * m:4 + 2 * m]
    theta_d = np.asarray(samples["theta_d"], float)
    diverged = bool(samples.get("diverged", False))
    t_event = samples.get("t_event_s", math.nan)
    t_event = float(t_event) if t_event is not None else math.nan
    t_div = (t_event if math.isfinite(t_event) else float(t[-1])) if diverged and n else math.nan
    return dict(t=t, theta=theta, theta_d=theta_d, e=theta_d - theta, delta=alpha - theta,
                q=q, v=np.asarray(samples["tip_deflection"], float),
                u=np.asarray(samples["u"], float), m=m, diverged=diverged, t_div=t_div,
                x=x)


def _rms(t, y) -> float:
    """Time-weighted RMS sqrt(∫y² dt / T) (trapezoid rule; one sample: |y|).

    NaN samples (no reference or torque recorded for that state, e.g. the last state of a
    real-time run, which nothing answers after the end) are left out, not propagated: the
    integral runs over the samples that exist. A run that went non-finite is caught by the
    envelope and its outcome, not by this NaN.
    """
    y = np.asarray(y, float)
    t = np.asarray(t, float)
    ok = np.isfinite(y)
    if not ok.all():
        t, y = t[ok], y[ok]
    if y.size == 0:
        return math.nan
    if y.size == 1 or t[-1] <= t[0]:
        return float(np.sqrt(np.mean(y**2)))
    return float(np.sqrt(np.trapezoid(y**2, t) / (t[-1] - t[0])))


def _peak(y) -> float:
    y = np.asarray(y, float)
    return float(np.nanmax(np.abs(y))) if y.size else math.nan


def estimate_metrics(samples) -> dict:
    """How well the state estimate ``x_hat`` followed the true state ``x`` (runs on
    estimates; {} when no row has both).

    RMS over the rows that have both (plain means over samples, one per control period):

    * ``q_rms_error_ratio``: ‖q̂ − q‖ over ‖q‖, every modal coordinate together
      (sqrt(Σ (q̂ − q)²) / sqrt(Σ q²)); ``q_dot_rms_error_ratio`` the same for q̇; per
      coordinate in ``q_rms_error_ratio_per_mode`` / ``q_dot_..._per_mode``
      (``link<i>_mode<j>``: RMS(q̂_ij − q_ij) / RMS(q_ij)).
    * ``theta_rms_error_rad``, ``alpha_rms_error_rad`` [rad] and
      ``theta_dot_rms_error_rad_per_s`` [rad/s], per joint, and
      ``theta_dot_rms_error_ratio`` (over RMS θ̇).
    """
    x_hat = samples.get("x_hat") if hasattr(samples, "get") else None
    if x_hat is None:
        return {}
    x = np.asarray(samples["x"], float)
    x_hat = np.asarray(x_hat, float)
    if x_hat.shape != x.shape or (hasattr(samples, "meta")
                                  and samples.meta.get("x_is_estimate")):
        return {}
    ok = np.isfinite(x_hat).all(1) & np.isfinite(x).all(1)
    if not ok.any():
        return {}
    x, x_hat = x[ok], x_hat[ok]
    m = (x.shape[1] - 8) // 4
    sl = {"theta": slice(0, 2), "q": slice(2, 2 + 2 * m), "alpha": slice(2 + 2 * m, 4 + 2 * m)}
    half = 4 + 2 * m
    sl.update({f"{k}_dot": slice(v.start + half, v.stop + half) for k, v in list(sl.items())})
    err = x_hat - x

    def rms(a):
        return np.sqrt(np.mean(a**2, axis=0))

    def ratio(key):
        e, v = err[:, sl[key]], x[:, sl[key]]
        total = float(np.sqrt((e**2).sum() / max((v**2).sum(), 1e-300)))
        per = rms(e) / np.maximum(rms(v), 1e-300)
        return total, per

    names = [f"link{i}_mode{j}" for i in (1, 2) for j in range(1, m + 1)]
    q_total, q_per = ratio("q")
    qd_total, qd_per = ratio("q_dot")
    _, thd_per = ratio("theta_dot")
    return {
        "rows": int(ok.sum()),
        "q_rms_error_ratio": q_total,
        "q_dot_rms_error_ratio": qd_total,
        "q_rms_error_ratio_per_mode": dict(zip(names, q_per.tolist(), strict=True)),
        "q_dot_rms_error_ratio_per_mode": dict(zip(names, qd_per.tolist(), strict=True)),
        "theta_rms_error_rad": rms(err[:, sl["theta"]]).tolist(),
        "alpha_rms_error_rad": rms(err[:, sl["alpha"]]).tolist(),
        "theta_dot_rms_error_rad_per_s": rms(err[:, sl["theta_dot"]]).tolist(),
        "theta_dot_rms_error_ratio": thd_per.tolist(),
    }


def _settle_time(t, e, frac=0.01, hold=0.5) -> float:
    """First time after which |e| stays below ``frac`` of its peak to the end of the run.

    NaN if it never does, or if the final stretch below the threshold is shorter than
    ``hold`` [s] (a zero crossing at the end of the run is not settling).
    """
    a = np.abs(np.asarray(e, float))
    if a.size == 0:
        return math.nan
    peak = float(np.nanmax(a))
    if peak == 0.0:
        return float(t[0])
    above = np.flatnonzero(a >= frac * peak)
    last = int(above[-1])
    if last == a.size - 1 or t[-1] - t[last + 1] < hold:
        return math.nan
    return float(t[last + 1])


def _decay_rate(t, e, t_d) -> float:
    """Exponential decay rate λ [1/s] of |e| over the window t ≥ t_d (half-window peaks).

    With W = t_end − t_d and t_m = t_d + W/2: λ = ln(P1 / P2) / (W/2), P1 = max |e| over
    [t_d, t_m), P2 = max |e| over [t_m, t_end]. Exact for A e^(−λt) (oscillating or not);
    λ ≈ 0 for a persisting oscillation whose period is shorter than W/2; λ < 0 for a growing
    error; +inf if the second half is exactly zero. NaN with fewer than 4 samples.
    """
    mask = t >= t_d
    if np.count_nonzero(mask) < 4:
        return math.nan
    tt, a = t[mask], np.abs(e[mask])
    t_m = tt[0] + 0.5 * (tt[-1] - tt[0])
    first, second = a[tt < t_m], a[tt >= t_m]
    if first.size == 0 or second.size == 0:
        return math.nan
    p1, p2 = float(np.max(first)), float(np.max(second))
    if p2 == 0.0:
        return math.inf if p1 > 0.0 else math.nan
    if p1 == 0.0:
        return -math.inf
    return float(math.log(p1 / p2) / (t_m - tt[0]))


# ------------------------------------------------------------------------------------------
# the envelope decay and the quasi-steady manifold
# ------------------------------------------------------------------------------------------
#: Segment of the envelope decay fit [s]: at least one period of the slowest lightly damped
#: closed-loop pair of both composites (3.7-3.9 rad/s, ζ 0.13-0.18: period 1.6-1.75 s).
DECAY_SEGMENT = 2.0
#: Fewest segments (periods) a decay window must hold to be judged.
DECAY_MIN_SEGMENTS = 3


def envelope_decay(t, e, t0, t1=None, segment=DECAY_SEGMENT) -> dict:
    """Exponential decay rate of the envelope of |e| over [t0, t1], by a log-linear fit.

    The window is cut into whole segments of length ``segment`` (at least one period of
    the slowest oscillation, so each segment's max |e| samples the envelope); λ is minus
    the least-squares slope of ln(max |e| per segment) against the segment's time of that
    max. Exact for A e^(−λt) cos(ωt + φ) whatever ω; λ ≈ 0 for a persisting error, λ < 0
    for a growing one.

    Returns
    -------
    dict
        ``rate_per_s`` (λ, NaN when fewer than :data:`DECAY_MIN_SEGMENTS` segments fit in
        the window or the error is exactly zero), ``r2`` (of the fit), ``segments``,
        ``window_s`` [t0, t1 actually used], ``segment_s``.
    """
    t = np.asarray(t, float)
    a = np.abs(np.asarray(e, float))
    t1 = float(t[-1]) if t1 is None or not t.size else min(float(t1), float(t[-1]))
    n_seg = int(math.floor((t1 - t0) / segment + 1e-9)) if t1 > t0 else 0
    out = dict(rate_per_s=math.nan, r2=math.nan, segments=n_seg, window_s=[t0, t1],
               segment_s=float(segment))
    if n_seg < DECAY_MIN_SEGMENTS:
        return out
    tm, lm = [], []
    for k in range(n_seg):
        lo, hi = t0 + k * segment, t0 + (k + 1) * segment
        sel = (t >= lo) & (t < hi) if k < n_seg - 1 else (t >= lo) & (t <= hi)
        if not np.any(sel):
            return out
        i = int(np.argmax(a[sel]))
        peak = float(a[sel][i])
        if not (peak > 0.0 and math.isfinite(peak)):
            return out
        tm.append(float(t[sel][i]))
        lm.append(math.log(peak))
    tm, lm = np.array(tm), np.array(lm)
    slope, icpt = np.polyfit(tm, lm, 1)
    res = lm - (slope * tm + icpt)
    tot = float(np.sum((lm - lm.mean()) ** 2))
    out["rate_per_s"] = float(-slope)
    out["r2"] = float(1.0 - np.sum(res**2) / tot) if tot > 0 else 1.0
    return out


_MANIFOLDS: dict = {}


def manifold_series(samples, params: ArmParams | None = None):
    """q̄ (N, 2m) and δ̄ (N, 2) [rad] of every sample on the nominal model's quasi-steady
    manifold at the sample's θ, θ̇ and ū (paper eqs. 22-23).

    Computed with :class:`flex_fast_hinf.core.Manifold` (the manifold conditions q̈ = 0,
    δ̈ = 0; equal to :meth:`SingularPerturbation.manifold` to rounding, see its tests) on
    ``params`` (default Table I) with the samples' number of modes. Rows without a ū
    (NaN) give NaN.
    """
    from flex_fast_hinf.core import Manifold
    from flex_plant_sim.model import ArmModel

    m = _mode_count(samples)
    params = dataclasses.replace(params if params is not None else ArmParams(), modes=m)
    key = tuple(sorted(params.to_dict().items()))
    if key not in _MANIFOLDS:
        _MANIFOLDS[key] = Manifold(ArmModel(params))
    man = _MANIFOLDS[key]
    x = np.asarray(samples["x"], float)
    n = x.shape[0]
    u_bar = np.asarray(samples.get("u_bar", np.full((n, 2), np.nan)), float)
    half = x.shape[1] // 2
    return man.series(x[:, :2], x[:, half:half + 2], u_bar)


# ------------------------------------------------------------------------------------------
# the metrics
# ------------------------------------------------------------------------------------------
def _phi_l(m, params):
    from flex_plant_sim.model import ArmModel

    model = ArmModel(dataclasses.replace(params if params is not None else ArmParams(),
                                         modes=m))
    return model.link1.phi_l, model.link2.phi_l


def _nn_share(t, f_hat, u_bar, sel):
    """RMS f̂_i / RMS ū_i over the rows ``sel`` (NaN without f̂)."""
    out = []
    for i in range(2):
        f, u = f_hat[sel, i], u_bar[sel, i]
        ok = np.isfinite(f) & np.isfinite(u)
        if np.count_nonzero(ok) < 2:
            out.append(math.nan)
            continue
        den = _rms(t[sel][ok], u[ok])
        out.append(_rms(t[sel][ok], f[ok]) / den if den > 0 else math.nan)
    return out


def metrics(samples, t_d: float = T_D, *, params: ArmParams | None = None,
            segment: float = DECAY_SEGMENT, manifold: bool = True,
            limits: ArmParams | None = None) -> dict:
    """Numbers of one run, per joint / link i ∈ {1, 2} (flat dict, unit in each key).

    Parameters
    ----------
    samples : dict
        A samples dict (see the module docstring). Times are used as given (the motion is
        taken to start at t = 0).
    t_d : float
        End of the motion [s]; "after t_d" windows are t > t_d.
    params : ArmParams, optional
        The NOMINAL arm whose quasi-steady manifold defines the off-manifold metrics
        (default Table I; the samples' number of modes is used).
    segment : float
        Segment of the envelope decay fit [s] (:func:`envelope_decay`): at least one period
        of the slowest closed-loop pole.
    manifold : bool
        Compute the off-manifold metrics (needs ``u_bar``; about 1 s per 10⁴ samples).
    limits : ArmParams, optional
        The plant whose motor limits (``torque_max``, ``torque_rate_max``) the applied
        torque is checked against (default ``params``, else Table I).

    Returns
    -------
    dict
        With e = θd − θ, δ = α − θ, q_ij the j-th modal coordinate of link i, v_i = v_i(l)
        the tip deflection of link i and u_i the joint torque; RMS = sqrt(∫y² dt / T)
        (trapezoid rule over the samples), peak = max |y|:

        - ``e{i}_rms_rad``, ``e{i}_peak_rad``, ``e{i}_final_rad`` (signed, last sample);
        - ``e{i}_rms_after_td_rad``, ``e{i}_p2p_after_td_rad`` (max e − min e over t > t_d);
        - ``e{i}_settle_1pct_s``: the first time after which |e_i| stays below 1 % of its
          peak until the end of the run (NaN = it never does, or the final stretch below
          is shorter than 0.5 s);
        - ``e{i}_decay_rate_per_s``: exponential decay rate λ of |e_i| after t_d from the
          peaks of the two halves of [t_d, t_end]: λ = ln(P1/P2)/(W/2), W = t_end − t_d
          (exact for A e^(−λt); λ ≈ 0: the error persists; λ < 0: it grows);
        - ``delta{i}_peak_rad``, ``delta{i}_rms_rad``, ``delta{i}_rms_after_td_rad``;
        - ``q{i}{j}_peak_sqrtkg_m``, ``q{i}{j}_rms_sqrtkg_m`` for j = 1..m (mass-normalised
          modal coordinates: v = φ q with φ in m/(kg^0.5 m));
        - ``v{i}_peak_m``, ``v{i}_rms_m``, ``v{i}_rms_after_td_m``;
        - ``u{i}_peak_Nm``, ``u{i}_rms_Nm``;
        - ``diverged`` (bool), ``t_diverged_s`` (the envelope event of a run that did not
          finish: ``t_event_s``, else its last sample; NaN when finished), ``outcome``,
          ``cause``, ``t_end_s``, ``t_d_s``, ``modes``.

        Valid claim metrics (docs/STUDY.md, "Metrics"):

        - ``e{i}_decay_env_per_s``, ``e{i}_decay_env_r2``: envelope decay rate of |e_i|
          over [t_d, t_end] fitted to the per-segment maxima (:func:`envelope_decay`);
          NaN when fewer than 3 segments of ``segment`` fit (``decay_segments``,
          ``decay_segment_s``). ``e{i}_decay_rate_per_s`` above compares the maxima of the
          two halves of the window: with 1 s halves it is shorter than the 1.75 s period of
          the slowest pair and misleads; kept for continuity, not used by the claims;
        - off the quasi-steady manifold of the nominal model (:func:`manifold_series`):
          ``delta{i}_offman_rms_rad``, ``delta{i}_offman_rms_after_td_rad``,
          ``delta{i}_offman_peak_rad`` (δ − δ̄), ``q{i}{j}_offman_rms_sqrtkg_m``,
          ``q{i}{j}_offman_rms_after_td_sqrtkg_m`` (q − q̄), ``v{i}_offman_rms_m``,
          ``v{i}_offman_rms_after_td_m`` (residual tip vibration v − v̄ after t_d),
          ``v{i}_offman_peak_m``;
        - ``uf{i}_rms_Nm`` (the fast torque), ``ubar{i}_rms_Nm``;
        - the motor limits (a run can stay in its envelope while its loop oscillates,
          held by the slew-rate limit): ``slew_limited_fraction`` (share of periods in
          which the applied torque of a joint changed by ≥ 99.9 % of torque_rate_max · dt),
          ``saturated_fraction`` (|u_applied| ≥ 99.9 % of torque_max on a joint),
          ``u_cmd_minus_applied_rms_Nm`` (command minus applied torque, both joints);
        - the NN: ``fhat{i}_share`` and ``fhat{i}_share_after_td`` (RMS f̂_i / RMS ū_i),
          ``w_norm_final``, ``v_norm_final``, ``v_norm_initial``, ``w_norm_max``,
          ``z_norm_max`` (NaN for other slow controllers).

        Windows with no samples give NaN.
    """
    s = _signals(samples)
    t = s["t"]
    after = t > t_d
    out: dict = {}
    for i in range(2):
        j = i + 1
        e = s["e"][:, i]
        out[f"e{j}_rms_rad"] = _rms(t, e)
        out[f"e{j}_peak_rad"] = _peak(e)
        finite = e[np.isfinite(e)]
        out[f"e{j}_final_rad"] = float(finite[-1]) if finite.size else math.nan
        ea = e[after]
        out[f"e{j}_rms_after_td_rad"] = _rms(t[after], ea)
        ea_ok = ea[np.isfinite(ea)]
        out[f"e{j}_p2p_after_td_rad"] = float(np.ptp(ea_ok)) if ea_ok.size else math.nan
        out[f"e{j}_settle_1pct_s"] = _settle_time(t, e, 0.01)
        out[f"e{j}_decay_rate_per_s"] = _decay_rate(t, e, t_d)
        env = envelope_decay(t, e, t_d, segment=segment)
        out[f"e{j}_decay_env_per_s"] = env["rate_per_s"]
        out[f"e{j}_decay_env_r2"] = env["r2"]
        if i == 0:
            out["decay_segments"] = env["segments"]
            out["decay_segment_s"] = env["segment_s"]
    for i in range(2):
        j = i + 1
        d = s["delta"][:, i]
        out[f"delta{j}_peak_rad"] = _peak(d)
        out[f"delta{j}_rms_rad"] = _rms(t, d)
        out[f"delta{j}_rms_after_td_rad"] = _rms(t[after], d[after])
    for i in range(2):
        for k in range(s["m"]):
            qk = s["q"][:, i, k]
            out[f"q{i + 1}{k + 1}_peak_{_Q_UNIT}"] = _peak(qk)
            out[f"q{i + 1}{k + 1}_rms_{_Q_UNIT}"] = _rms(t, qk)
    for i in range(2):
        j = i + 1
        v = s["v"][:, i]
        out[f"v{j}_peak_m"] = _peak(v)
        out[f"v{j}_rms_m"] = _rms(t, v)
        out[f"v{j}_rms_after_td_m"] = _rms(t[after], v[after])
    for i in range(2):
        u = s["u"][:, i]
        out[f"u{i + 1}_peak_Nm"] = _peak(u)
        out[f"u{i + 1}_rms_Nm"] = _rms(t, u)
    _extra_metrics(out, samples, s, t_d, params, manifold)
    _limit_metrics(out, samples, s, limits if limits is not None else params)
    out["diverged"] = s["diverged"]
    out["t_diverged_s"] = s["t_div"]
    out["outcome"] = str(samples.get("outcome", "diverged" if s["diverged"] else "finished"))
    out["cause"] = str(samples.get("cause", "") or "")
    out["t_end_s"] = float(t[-1]) if t.size else math.nan
    out["t_d_s"] = float(t_d)
    out["modes"] = s["m"]
    return out


def _limit_metrics(out, samples, s, limits):
    """How much of the run the motor limits shaped (see :func:`metrics`)."""
    p = limits if limits is not None else ArmParams()
    t = s["t"]
    n = len(t)
    out.update(slew_limited_fraction=math.nan, saturated_fraction=math.nan,
               u_cmd_minus_applied_rms_Nm=math.nan)
    ua = samples.get("u_applied")
    if ua is None or n < 3:
        return
    ua = np.asarray(ua, float).reshape(n, 2)
    if not np.isfinite(ua).any():
        return
    dt = float(np.median(np.diff(t)))
    step = np.abs(np.diff(ua, axis=0))  # row k: the change applied over period k → k + 1
    ok = np.isfinite(step).all(axis=1)
    lim = 0.999 * p.torque_rate_max * dt
    out["slew_limited_fraction"] = float(np.mean((step[ok] >= lim).any(axis=1)))
    sat = (np.abs(ua[1:]) >= 0.999 * p.torque_max).any(axis=1)
    out["saturated_fraction"] = float(np.mean(sat[ok]))
    u = s["u"][:-1]  # command k is applied over period k → k + 1 (row k + 1 of u_applied)
    d = (u - ua[1:])
    fin = np.isfinite(d).all(axis=1)
    if fin.sum() > 1:
        out["u_cmd_minus_applied_rms_Nm"] = float(np.sqrt(np.mean(np.sum(d[fin] ** 2, 1) / 2)))


def _extra_metrics(out, samples, s, t_d, params, manifold):
    """Off-manifold, fast-torque and NN metrics (see :func:`metrics`)."""
    t, m, n = s["t"], s["m"], len(s["t"])
    after = t > t_d
    nan2 = np.full((n, 2), np.nan)
    u_bar = np.asarray(samples.get("u_bar", nan2), float).reshape(n, 2) if n else nan2
    u_f = np.asarray(samples.get("u_f", nan2), float).reshape(n, 2) if n else nan2
    for i in range(2):
        ok = np.isfinite(u_f[:, i])
        out[f"uf{i + 1}_rms_Nm"] = _rms(t[ok], u_f[ok, i]) if ok.sum() > 1 else math.nan
        ok = np.isfinite(u_bar[:, i])
        out[f"ubar{i + 1}_rms_Nm"] = _rms(t[ok], u_bar[ok, i]) if ok.sum() > 1 else math.nan
    have_ubar = bool(n) and np.isfinite(u_bar).any()
    if manifold and have_ubar:
        q_bar, d_bar = manifold_series(samples, params)
        ok = np.isfinite(d_bar[:, 0])
        dq = s["q"].reshape(n, 2 * m) - q_bar
        dd = s["delta"] - d_bar
        phi1, phi2 = _phi_l(m, params)
        dv = np.stack([dq[:, :m] @ phi1, dq[:, m:] @ phi2], axis=1)
    else:
        ok = np.zeros(n, bool)
        dq = np.full((n, 2 * m), np.nan)
        dd = dv = nan2

    def rms(y, sel):
        sel = sel & ok
        return _rms(t[sel], y[sel]) if np.count_nonzero(sel) > 1 else math.nan

    def peak(y):
        return _peak(y[ok]) if ok.any() else math.nan

    every = np.ones(n, bool)
    for i in range(2):
        j = i + 1
        out[f"delta{j}_offman_rms_rad"] = rms(dd[:, i], every)
        out[f"delta{j}_offman_rms_after_td_rad"] = rms(dd[:, i], after)
        out[f"delta{j}_offman_peak_rad"] = peak(dd[:, i])
        for k in range(m):
            col = dq[:, i * m + k]
            out[f"q{j}{k + 1}_offman_rms_{_Q_UNIT}"] = rms(col, every)
            out[f"q{j}{k + 1}_offman_rms_after_td_{_Q_UNIT}"] = rms(col, after)
        out[f"v{j}_offman_rms_m"] = rms(dv[:, i], every)
        out[f"v{j}_offman_rms_after_td_m"] = rms(dv[:, i], after)
        out[f"v{j}_offman_peak_m"] = peak(dv[:, i])
    f_hat = np.asarray(samples.get("f_hat", nan2), float).reshape(n, 2) if n else nan2
    share = _nn_share(t, f_hat, u_bar, np.ones(n, bool))
    share_after = _nn_share(t, f_hat, u_bar, after)
    for i in range(2):
        out[f"fhat{i + 1}_share"] = share[i]
        out[f"fhat{i + 1}_share_after_td"] = share_after[i]
    for key in ("w_norm", "v_norm", "z_norm"):
        arr = np.asarray(samples.get(key, np.full(n, np.nan)), float).ravel() if n else []
        fin = arr[np.isfinite(arr)] if len(arr) else np.array([])
        if key != "z_norm":
            out[f"{key}_final"] = float(fin[-1]) if fin.size else math.nan
        if key == "v_norm":
            out["v_norm_initial"] = float(fin[0]) if fin.size else math.nan
        if key != "v_norm":
            out[f"{key}_max"] = float(fin.max()) if fin.size else math.nan
