"""The paper's claims, one by one, decided on SNHC's and SCLC's metrics
(:func:`check_claims`; the decision rules are in its docstring, the metrics in
:mod:`flex_analysis.metrics`)."""

from __future__ import annotations

import math

from .metrics import _Q_UNIT, DECAY_MIN_SEGMENTS

__all__ = ["check_claims"]


_CLAIMS = (
    ("tracking", "SNHC's tracking errors are damped and decay faster, while SCLC's persist"),
    ("deflection", "SNHC gives smaller joint deflections δ = α − θ"),
    ("mode1", "SNHC excites the first modes (q11, q21) less"),
    ("mode2", "SNHC excites the second modes (q12, q22) less"),
    ("tip", "SNHC gives smaller tip deflections v1(l), v2(l)"),
    ("torque", "SNHC needs smaller torques u1, u2"),
)


def _nan(x) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def _g(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "nan"
    return f"{x:.3g}"


def _better(m_a, m_b, keys, label, unit):
    """Both joints/links: SNHC's value beats SCLC's for every key.

    ``keys`` holds (pattern with ``{i}``, name, sense) with sense '<' (smaller is better) or
    '>' (larger is better). Returns (holds, text).
    """
    ok, parts = True, []
    for i in (1, 2):
        sub = []
        for pat, name, sense in keys:
            key = pat.format(i=i)
            a, b = (math.nan if v is None else v for v in (m_a.get(key), m_b.get(key)))
            this = bool(a < b) if sense == "<" else bool(a > b)  # NaN compares False
            ok &= this
            sub.append(f"{name} {_g(a)} vs {_g(b)}{'' if this else ' ✗'}")
        parts.append(f"{label} {i}: " + ", ".join(sub))
    return ok, "; ".join(parts) + f" [{unit}]"


def check_claims(m_snhc: dict, m_sclc: dict) -> list[dict]:
    """Decide the paper's claims on SNHC's and SCLC's metrics (of
    :func:`flex_analysis.metrics.metrics`).

    Decision rules ("both" = joints / links 1 AND 2; every comparison strict, SNHC first;
    a NaN makes the comparison fail). The flexible-mode claims are decided on what the
    fast controller acts on: the motion off the quasi-steady manifold of the nominal model
    (q − q̄, δ − δ̄, v − v̄), over the run and as residual vibration after t_d; peaks are
    reported beside them but do not decide (they mostly measure the quasi-static response
    set by ū).

    1. *Tracking errors damped, decay faster; SCLC's persist*: for both joints the
       envelope decay rate of |e| over [t_d, t_end] is larger for SNHC
       (``e{i}_decay_env_per_s``, a log-linear fit to per-segment maxima, segments of at
       least one period of the slowest closed-loop pole) AND SNHC's RMS error after t_d is
       smaller (``e{i}_rms_after_td_rad``). Not applicable when the window holds fewer
       than 3 segments (run too short).
    2. *Smaller joint deflections*: for both joints, RMS of δ − δ̄ AND its RMS after t_d
       smaller.
    3. *Less excited first modes*: for both links, RMS of q_i1 − q̄_i1 AND its RMS after
       t_d smaller.
    4. *Less excited second modes*: as 3 for q_i2; applicable only when both runs have
       ≥ 2 modes per link (otherwise ``holds`` = False and ``applicable`` = False).
    5. *Smaller tip deflections*: for both links, RMS of v_i − v̄_i AND the residual tip
       vibration (its RMS after t_d) smaller.
    6. *Smaller torques*: for both joints, peak AND RMS of u_i smaller.

    A claim whose deciding metrics are not all defined (NaN: e.g. no samples after t_d) is
    not applicable (``holds`` False) unless a run diverged.

    Divergence (the run left its envelope: ``diverged``): if SNHC diverged no claim holds;
    if only SCLC diverged every applicable claim holds (the baseline failed; its metrics
    over a truncated run decide nothing).

    Returns
    -------
    list of dict
        One per claim: ``id``, ``claim``, ``holds`` (bool), ``numbers`` (the values that
        decide it, then the peaks), ``applicable`` (bool), ``rule``, ``deciding`` (the
        metric keys that decide it, patterns with ``{i}``).
    """
    rules = {
        "tracking": "both joints: envelope decay rate over [t_d, t_end] larger AND RMS error "
                    "after t_d smaller",
        "deflection": "both joints: RMS of δ − δ̄ AND its RMS after t_d smaller",
        "mode1": "both links: RMS of q_i1 − q̄_i1 AND its RMS after t_d smaller",
        "mode2": "both links: RMS of q_i2 − q̄_i2 AND its RMS after t_d smaller (needs ≥ 2 "
                 "modes per link)",
        "tip": "both links: RMS of v_i − v̄_i AND the residual tip vibration (its RMS after "
               "t_d) smaller",
        "torque": "both joints: peak AND RMS of u_i smaller",
    }
    q = _Q_UNIT
    specs = {
        "tracking": ([("e{i}_decay_env_per_s", "λ_env", ">"),
                      ("e{i}_rms_after_td_rad", "RMS after t_d", "<")], "joint", "1/s; rad",
                     [("e{i}_peak_rad", "peak")]),
        "deflection": ([("delta{i}_offman_rms_rad", "RMS off-manifold", "<"),
                        ("delta{i}_offman_rms_after_td_rad", "after t_d", "<")], "joint",
                       "rad", [("delta{i}_peak_rad", "peak δ")]),
        "mode1": ([(f"q{{i}}1_offman_rms_{q}", "RMS off-manifold", "<"),
                   (f"q{{i}}1_offman_rms_after_td_{q}", "after t_d", "<")], "link",
                  "kg^0.5 m", [(f"q{{i}}1_peak_{q}", "peak q")]),
        "mode2": ([(f"q{{i}}2_offman_rms_{q}", "RMS off-manifold", "<"),
                   (f"q{{i}}2_offman_rms_after_td_{q}", "after t_d", "<")], "link",
                  "kg^0.5 m", [(f"q{{i}}2_peak_{q}", "peak q")]),
        "tip": ([("v{i}_offman_rms_m", "RMS off-manifold", "<"),
                 ("v{i}_offman_rms_after_td_m", "residual after t_d", "<")], "link", "m",
                [("v{i}_peak_m", "peak v")]),
        "torque": ([("u{i}_peak_Nm", "peak", "<"), ("u{i}_rms_Nm", "RMS", "<")], "joint",
                   "N m", []),
    }
    div_a, div_b = bool(m_snhc.get("diverged")), bool(m_sclc.get("diverged"))
    out = []
    for cid, text in _CLAIMS:
        keys, label, unit, beside = specs[cid]
        applicable = True
        holds, numbers = _better(m_snhc, m_sclc, keys, label, unit)
        if beside:
            numbers += "; beside: " + "; ".join(
                f"{label} {i}: {name} {_g(m_snhc.get(k.format(i=i)))} vs "
                f"{_g(m_sclc.get(k.format(i=i)))}" for k, name in beside for i in (1, 2))
        if cid == "mode2" and min(int(m_snhc.get("modes", 0) or 0),
                                  int(m_sclc.get("modes", 0) or 0)) < 2:
            applicable, holds = False, False
            numbers = (f"not applicable: modes per link SNHC {m_snhc.get('modes')}, "
                       f"SCLC {m_sclc.get('modes')} (second modes need ≥ 2)")
        if cid == "tracking":
            segs = [m.get("decay_segments") for m in (m_snhc, m_sclc)]
            short = [x for x in segs if x is not None and x < DECAY_MIN_SEGMENTS]
            if short and not (div_a or div_b):
                applicable, holds = False, False
                numbers = (f"not applicable: the window after t_d holds {min(short)} "
                           f"segment(s) of {_g(m_snhc.get('decay_segment_s'))} s, fewer than "
                           f"{DECAY_MIN_SEGMENTS} (run too short); " + numbers)
        missing = [k.format(i=i) for k, _, _ in keys for i in (1, 2)
                   for m in (m_snhc, m_sclc) if _nan(m.get(k.format(i=i)))]
        if applicable and missing and not (div_a or div_b):
            applicable, holds = False, False
            numbers = (f"not decidable: {', '.join(sorted(set(missing)))} not defined (run too "
                       f"short for the window?); " + numbers)
        if applicable and div_a:
            holds = False
            numbers = f"SNHC diverged at t = {_g(m_snhc.get('t_diverged_s'))} s; " + numbers
        elif applicable and div_b:
            holds = True
            numbers = (f"SCLC diverged at t = {_g(m_sclc.get('t_diverged_s'))} s, SNHC did "
                       f"not; " + numbers)
        out.append(dict(id=cid, claim=text, holds=bool(holds), numbers=numbers,
                        applicable=applicable, rule=rules[cid],
                        deciding=[k for k, _, _ in keys]))
    return out
