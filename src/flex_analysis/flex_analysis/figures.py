"""Paper-style figures: Figs. 5-10 with every run overlaid (:func:`plot_figures`), Fig. 4,
the multiplicative uncertainty of the neglected modes against |W_t(jω)|
(:func:`plot_fig4`, :func:`neglected_mode_uncertainty`), and the styles the package's other
figures share (``_RC``, ``_STYLES``).

The runs are *samples* dicts (:mod:`flex_analysis.metrics`). matplotlib is imported lazily
(Agg canvas, no pyplot) so that worker processes which only run simulations or compute
metrics do not pay for it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from flex_plant_sim.params import ArmParams

from .metrics import T_D, _signals

__all__ = ["FIGURE_FILES", "neglected_mode_uncertainty", "plot_fig4", "plot_figures"]


#: Figure number -> file name written by :func:`plot_figures` / :func:`plot_fig4`.
FIGURE_FILES = {
    4: "fig04_uncertainty.png",
    5: "fig05_tracking.png",
    6: "fig06_joint_deflection.png",
    7: "fig07_first_modes.png",
    8: "fig08_second_modes.png",
    9: "fig09_tip_deflection.png",
    10: "fig10_torque.png",
}


# ------------------------------------------------------------------------------------------
# styles
# ------------------------------------------------------------------------------------------
_RC = {
    "font.family": "serif",
    "font.serif": ["DejaVu Serif"],
    "mathtext.fontset": "dejavuserif",
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "xtick.direction": "in",
    "ytick.direction": "in",
    "xtick.top": True,
    "ytick.right": True,
    "axes.grid": True,
    "grid.linestyle": ":",
    "grid.linewidth": 0.5,
    "grid.alpha": 0.7,
    "axes.linewidth": 0.7,
    "lines.linewidth": 1.2,
    "legend.frameon": True,
    "legend.framealpha": 0.9,
    "legend.edgecolor": "0.7",
    "figure.dpi": 100,
    "savefig.dpi": 200,
    "axes.formatter.limits": (-3, 4),
    "axes.formatter.use_mathtext": True,
}


_STYLES = (
    dict(color="#1f4e9c", ls="-", lw=1.3),
    dict(color="#c0392b", ls="-.", lw=1.3),
    dict(color="#2e8b57", ls="--", lw=1.2),
    dict(color="#7d3c98", ls=":", lw=1.4),
    dict(color="#b9770e", ls=(0, (5, 1, 1, 1)), lw=1.2),
)
_REF_STYLE = dict(color="0.25", ls="--", lw=0.9)


# ------------------------------------------------------------------------------------------
# Figs. 5-10
# ------------------------------------------------------------------------------------------
def _figure(nrows, ncols, height):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, height), layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
    return fig, axes


def _label(name, s):
    return f"{name} (diverged at {s['t_div']:.3g} s)" if s["diverged"] else name


def _mark_td(ax, t_d, t_max):
    if t_d is not None and t_d < t_max:
        ax.axvline(t_d, color="0.55", lw=0.7, ls=":", zorder=0)
        ax.text(t_d, 0.03, r" $t_d$", transform=ax.get_xaxis_transform(), ha="left",
                va="bottom", fontsize=7, color="0.4")


def _clip_ylim(ax, data_ok):
    """If a diverged run would squash the axes, keep the limits of the healthy runs."""
    if not data_ok:
        return
    lo = min(float(np.nanmin(d)) for d in data_ok)
    hi = max(float(np.nanmax(d)) for d in data_ok)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1e-12) * 0.1
    ax.set_ylim(lo - pad, hi + pad)


def _panels(fig, axes, sigs, getter, ylabels, titles, scale, t_d, ref=None, legend=True):
    """Draw one signal per panel for every run; ``getter(s, k)`` gives panel k's data."""
    t_max = max(float(s["t"][-1]) for s in sigs.values())
    any_div = any(s["diverged"] for s in sigs.values())
    for k, ax in enumerate(axes):
        healthy = []
        for r, (name, s) in enumerate(sigs.items()):
            y = getter(s, k)
            if y is None:
                continue
            y = y * scale
            ax.plot(s["t"], y, label=_label(name, s), **_STYLES[r % len(_STYLES)])
            if not s["diverged"]:
                healthy.append(y)
        if ref is not None:
            s = next(iter(sigs.values()))  # the same reference for every run
            ax.plot(s["t"], ref(s, k) * scale, label=r"$\theta_d$", **_REF_STYLE)
            healthy.append(ref(s, k) * scale)
        if any_div:
            _clip_ylim(ax, healthy)
        ax.set_ylabel(ylabels[k])
        ax.set_title(titles[k])
        ax.set_xlim(0.0, t_max)
        _mark_td(ax, t_d, t_max)
    if legend:
        axes[0].legend(loc="best")


def _save(fig, out_dir, num, title):
    fig.suptitle(f"Fig. {num} — {title}", fontsize=10)
    path = Path(out_dir) / FIGURE_FILES[num]
    fig.savefig(path)
    return path


def plot_figures(runs: dict, out_dir, t_d: float = T_D) -> list[Path]:
    """Figs. 5-10 of the paper with every run overlaid (PNG, 7 in wide, 200 dpi).

    Parameters
    ----------
    runs : dict
        Run name (legend label, e.g. 'SNHC', 'SCLC') -> samples dict. Only ``t``, ``x``,
        ``theta_d``, ``u`` and ``tip_deflection`` are needed.
    out_dir : path
        Created if missing.
    t_d : float
        End of the motion [s], marked by a dotted line.

    Returns
    -------
    list of Path
        The files written, in figure order (see :data:`FIGURE_FILES`); Fig. 8 only when some
        run has ≥ 2 modes per link. A diverged run is drawn up to its divergence (legend
        says when); the axes keep the healthy runs' range.
    """
    import matplotlib

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sigs = {name: _signals(s) for name, s in runs.items()}
    if not sigs:
        raise ValueError("runs: expected at least one samples dict")
    paths = []
    with matplotlib.rc_context(_RC):
        # Fig. 5: tracking, θ and θd (top), errors (bottom)
        fig, ax = _figure(2, 2, 4.8)
        _panels(fig, ax[0], sigs, lambda s, k: s["theta"][:, k],
                [r"$\theta_1$ [rad]", r"$\theta_2$ [rad]"],
                ["(a) Joint 1 angle", "(b) Joint 2 angle"], 1.0, t_d,
                ref=lambda s, k: s["theta_d"][:, k])
        _panels(fig, ax[1], sigs, lambda s, k: s["e"][:, k],
                [r"$e_1 = \theta_{d1} - \theta_1$ [mrad]",
                 r"$e_2 = \theta_{d2} - \theta_2$ [mrad]"],
                ["(c) Joint 1 tracking error", "(d) Joint 2 tracking error"], 1e3, t_d,
                legend=False)
        for a in ax[1]:
            a.set_xlabel("Time $t$ [s]")
        paths.append(_save(fig, out_dir, 5, "Joint trajectory tracking"))
        # Fig. 6: joint deflections
        fig, ax = _figure(1, 2, 2.7)
        _panels(fig, ax[0], sigs, lambda s, k: s["delta"][:, k],
                [r"$\delta_1 = \alpha_1 - \theta_1$ [mrad]",
                 r"$\delta_2 = \alpha_2 - \theta_2$ [mrad]"],
                ["(a) Joint 1", "(b) Joint 2"], 1e3, t_d)
        for a in ax[0]:
            a.set_xlabel("Time $t$ [s]")
        paths.append(_save(fig, out_dir, 6, "Joint deflections"))
        # Figs. 7-8: modal coordinates
        for mode, num, word in ((1, 7, "First"), (2, 8, "Second")):
            if not any(s["m"] >= mode for s in sigs.values()):
                continue
            fig, ax = _figure(1, 2, 2.7)
            _panels(fig, ax[0], sigs,
                    lambda s, k, j=mode: s["q"][:, k, j - 1] if s["m"] >= j else None,
                    [rf"$q_{{1{mode}}}$ [kg$^{{1/2}}$ m]", rf"$q_{{2{mode}}}$ [kg$^{{1/2}}$ m]"],
                    [f"(a) Link 1, mode {mode}", f"(b) Link 2, mode {mode}"], 1.0, t_d)
            for a in ax[0]:
                a.set_xlabel("Time $t$ [s]")
            paths.append(_save(fig, out_dir, num, f"{word} modal coordinates"))
        # Fig. 9: tip deflections
        fig, ax = _figure(1, 2, 2.7)
        _panels(fig, ax[0], sigs, lambda s, k: s["v"][:, k],
                [r"$v_1(l)$ [mm]", r"$v_2(l)$ [mm]"],
                ["(a) Link 1 tip", "(b) Link 2 tip"], 1e3, t_d)
        for a in ax[0]:
            a.set_xlabel("Time $t$ [s]")
        paths.append(_save(fig, out_dir, 9, "Tip deflections"))
        # Fig. 10: torques
        fig, ax = _figure(1, 2, 2.7)
        _panels(fig, ax[0], sigs, lambda s, k: s["u"][:, k],
                [r"$u_1$ [N m]", r"$u_2$ [N m]"], ["(a) Joint 1", "(b) Joint 2"], 1.0, t_d)
        for a in ax[0]:
            a.set_xlabel("Time $t$ [s]")
        paths.append(_save(fig, out_dir, 10, "Joint torques"))
    return paths


# ------------------------------------------------------------------------------------------
# Fig. 4: multiplicative uncertainty of the neglected modes
# ------------------------------------------------------------------------------------------
def _fast_model_delta(params: ArmParams, modes: int, theta2: float, zeta: float):
    """Damped fast model u_f → δ of ``params`` with ``modes`` per link: (A, B, C, freqs)."""
    from scipy.linalg import sqrtm

    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.singular import SingularPerturbation

    sp = SingularPerturbation(ArmModel(dataclasses.replace(params, modes=modes)))
    A, B = sp.fast_matrices(np.array([0.0, float(theta2)]))
    nf = A.shape[0] // 2
    n = nf - 2
    stiff = -A[nf:, :nf]
    A = A.copy()
    A[nf:, nf:] = -2.0 * zeta * np.real(sqrtm(stiff))
    C = np.zeros((2, 2 * nf))
    C[0, n], C[1, n + 1] = 1.0, 1.0
    freqs = np.sort(np.sqrt(np.abs(np.linalg.eigvals(stiff))))
    return A, B, C, freqs


def _freq_resp(A, B, C, D, w):
    """C (jωI − A)⁻¹ B + D for every ω, shape (len(w), p, m)."""
    eye = np.eye(A.shape[0])
    X = np.linalg.solve(1j * np.asarray(w)[:, None, None] * eye - A, B[None, :, :])
    return C @ X + D


def neglected_mode_uncertainty(params: ArmParams | None = None, theta2: float = 0.0,
                               w=None, zeta: float = 0.01) -> dict:
    """σ̄ of Δ_m(jω) = (G2(jω) − G1(jω)) G1(jω)⁻¹ (paper eq. 43) on a frequency grid.

    G_k is the fast model (:meth:`SingularPerturbation.fast_matrices` at θ̄ = [0, θ2]) of
    ``params`` with k modes per link, from u_f [N m] to the joint deflections z3 = δ [rad]
    (the outputs common to both models, so G1 and G2 are 2×2). The fast models are
    undamped; damping ratio ``zeta`` is added to every fast mode (velocity block
    −2ζ S^{1/2} with S the fast stiffness matrix) so that the peaks stay finite.

    Parameters
    ----------
    w : array_like, optional
        Frequencies [rad/s]; default 4000 log-spaced points over [0.1, 1e4] plus the
        natural frequencies of both fast models.

    Returns
    -------
    dict
        ``w`` [rad/s], ``sigma`` (σ̄ per frequency), ``freqs_1mode``, ``freqs_2mode``
        (fast natural frequencies [rad/s]), ``theta2``, ``zeta``.
    """
    params = params if params is not None else ArmParams()
    A1, B1, C1, f1 = _fast_model_delta(params, 1, theta2, zeta)
    A2, B2, C2, f2 = _fast_model_delta(params, 2, theta2, zeta)
    if w is None:
        w = np.unique(np.concatenate([np.logspace(-1, 4, 4000), f1, f2]))
    w = np.asarray(w, float)
    G1 = _freq_resp(A1, B1, C1, 0.0, w)
    G2 = _freq_resp(A2, B2, C2, 0.0, w)
    dm = np.linalg.solve(np.transpose(G1, (0, 2, 1)), np.transpose(G2 - G1, (0, 2, 1)))
    sig = np.linalg.svd(np.transpose(dm, (0, 2, 1)), compute_uv=False)[:, 0]  # (G2 − G1) G1⁻¹
    return dict(w=w, sigma=sig, freqs_1mode=f1, freqs_2mode=f2, theta2=float(theta2),
                zeta=float(zeta))


def _wt_mag(weights, w, epsilon=None):
    """|W_t(jω)| at physical frequencies ω [rad/s] (fast-time weights at p = j ε ω)."""
    if weights.time_scale == "fast" and epsilon is None:
        from flex_fast_hinf.design import design_model

        epsilon = design_model(ArmParams()).epsilon
    return weights.wt_magnitude(np.asarray(w, float), epsilon)


def _bands(w, bad):
    """Contiguous runs of ``bad`` grid points as [w_first, w_last] pairs."""
    out, start = [], None
    for k, b in enumerate(bad):
        if b and start is None:
            start = k
        if start is not None and (not b or k == len(bad) - 1):
            end = k if b else k - 1
            out.append([float(w[start]), float(w[end])])
            start = None
    return out


def plot_fig4(out_dir, params: ArmParams | None = None, theta2s=(0.0, math.pi / 6),
              zeta: float = 0.01) -> dict:
    """Fig. 4: σ̄(Δ_m(jω)) of the neglected modes against |W_t(jω)|.

    Draws σ̄ of :func:`neglected_mode_uncertainty` for each θ̄2 in ``theta2s`` and |W_t|
    of the paper's weights in the paper's fast time (25 p²/(p + 10)² at p = j ε ω, the
    faithful set), of the same weights read literally in physical time (25 s²/(s + 10)²)
    and of the tuned ones (:meth:`flex_fast_hinf.design.HinfWeights.tuned`). W_t *covers*
    the uncertainty when |W_t(jω)| ≥ σ̄(Δ_m(jω)) at every grid frequency and every θ̄2
    (Δ_m is a ratio of transfer functions: no state scaling enters it).

    Returns
    -------
    dict
        ``path`` (the PNG), ``zeta``, ``theta2`` (list), ``covers`` {weight set: bool},
        ``fail_bands`` {weight set: [[ω_lo, ω_hi], ...] in rad/s, union over θ̄2},
        ``sigma_max`` {θ̄2: (max σ̄, ω at the max)}, ``freqs_2mode`` {θ̄2: list}.
    """
    import matplotlib

    from flex_fast_hinf.design import HinfWeights

    params = params if params is not None else ArmParams()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = [neglected_mode_uncertainty(params, th, zeta=zeta) for th in theta2s]
    w = np.unique(np.concatenate([d["w"] for d in data]))
    data = [neglected_mode_uncertainty(params, th, w=w, zeta=zeta) for th in theta2s]
    from flex_fast_hinf.design import design_model

    eps = design_model(params).epsilon
    sets = {"paper": HinfWeights.paper(), "paper_physical": HinfWeights.paper_physical(),
            "tuned": HinfWeights.tuned()}
    mags = {k: _wt_mag(v, w, eps) for k, v in sets.items()}
    sig_all = np.max([d["sigma"] for d in data], axis=0)
    covers, fails = {}, {}
    for k, mag in mags.items():
        bad = mag < sig_all
        covers[k] = not bool(bad.any())
        fails[k] = _bands(w, bad)
    path = out_dir / FIGURE_FILES[4]
    with matplotlib.rc_context(_RC):
        from matplotlib.figure import Figure

        fig = Figure(figsize=(7.0, 3.6), layout="constrained")
        ax = fig.subplots()
        for r, d in enumerate(data):
            ax.loglog(w, d["sigma"], label=rf"$\bar\sigma(\Delta_m)$, $\bar\theta_2$ = "
                      rf"{math.degrees(d['theta2']):.0f}°", **_STYLES[r % len(_STYLES)])
        wt_styles = (dict(color="k", ls="--", lw=1.1), dict(color="0.3", ls="-.", lw=1.0),
                     dict(color="0.45", ls=":", lw=1.5))
        for (k, v), st in zip(sets.items(), wt_styles, strict=False):
            gain = "" if v.wt_gain == 1.0 else f"{v.wt_gain:g}"
            var = r"(\varepsilon s)" if v.time_scale == "fast" else "s"
            lab = (rf"$|W_t|$ {k}: {gain}${var}^2/({var}+{v.wt_corner:g})^2$"
                   f" ({'covers' if covers[k] else 'does not cover'})")
            ax.loglog(w, mags[k], label=lab, **st)
        ax.set_xlim(w[0], w[-1])
        lo = max(min(float(np.min(sig_all)), float(min(np.min(m) for m in mags.values()))),
                 1e-8)
        ax.set_ylim(lo, 10 ** math.ceil(math.log10(max(float(sig_all.max()), 30.0))))
        ax.set_xlabel(r"Frequency $\omega$ [rad/s]")
        ax.set_ylabel("Magnitude [–]")
        ax.legend(loc="lower right")
        ax.set_title(rf"Fast models $u_f \to \delta$, 2 vs 1 mode per link, "
                     rf"added damping $\zeta$ = {zeta:g}")
        fig.suptitle("Fig. 4 — Multiplicative uncertainty of the neglected modes and "
                     r"$|W_t(j\omega)|$", fontsize=10)
        fig.savefig(path)
    return dict(
        path=path, zeta=zeta, theta2=[float(t) for t in theta2s], covers=covers,
        fail_bands=fails,
        sigma_max={f"{d['theta2']:.4f}": (float(d["sigma"].max()),
                                          float(w[int(np.argmax(d["sigma"]))])) for d in data},
        freqs_2mode={f"{d['theta2']:.4f}": d["freqs_2mode"].tolist() for d in data},
        weights={k: dict(wt_gain=v.wt_gain, wt_corner=v.wt_corner, time_scale=v.time_scale)
                 for k, v in sets.items()}, epsilon=eps,
    )
