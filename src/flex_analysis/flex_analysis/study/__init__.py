"""The study behind the claims: every configuration against SCLC, with valid metrics.

:func:`study` runs, through the job runner (:mod:`flex_analysis.jobs`: a local process pool,
or Dask with ``scheduler``; longest first, progress on stderr, each result cached so that a
rerun or a resumed study runs only what is missing):

- the fast designs over the θ̄2 grid (faithful paper H∞, the paper's weights literally in
  physical time, the tuned set) with the damping of every closed-loop mode, and the check
  that the fast-time design mapped back equals the physical-time design;
- the slow loop's sensor choice (link angle θ or rotor angle α): continuous-time and
  sampled stability margins of the linearised composite loop (:func:`linearise_loop`,
  finite differences of the very controller objects), and runs of the paper's gains at
  several sample periods;
- the claims table of each configuration of :data:`CONFIGS` against :data:`BASELINE`
  (12 s runs, seeds of V̂(0) where the NN starts random), decided by
  :func:`flex_analysis.claims.check_claims` on the valid metrics (envelope decay over
  4-12 s, motion off the quasi-steady manifold, residual vibration after t_d);
- whether the NN learns (weight norms, the share of ū from f̂, hidden-unit spread), a
  learning-rate sweep over seeds, repeated go-and-return trials with the weights carried
  over (:func:`repeated_trials`), equal-effort trade-off curves, a Monte Carlo over plant
  mismatch (:func:`monte_carlo`), and the torque-limit, sensor-noise and one-period-delay
  scenarios;

and writes ``study.json``, ``study.md`` (tables, generated conclusions) and the figures
``fig_study_*.png``. Divergence is always the loop's envelope outcome
(``Samples.outcome``), never a threshold of this package.

The package, whose modules import one another one way (each only those listed before it):
:mod:`~flex_analysis.study.trajectories` (the references), :mod:`~flex_analysis.study.configs`
(the configurations and their stacks), :mod:`~flex_analysis.study.linear` (the linearised
loop, the sensor margins, the designs), :mod:`~flex_analysis.study.runs` (one run, the
process pool), :mod:`~flex_analysis.study.plots` (the figures),
:mod:`~flex_analysis.study.tables` (claims tables, trade-off),
:mod:`~flex_analysis.study.learning` (learning section, learning-rate sweep, repeated
trials, the mechanism of failing learning), :mod:`~flex_analysis.study.sets` (the named
sets against their targets), :mod:`~flex_analysis.study.montecarlo` (Monte Carlo,
scenarios),
:mod:`~flex_analysis.study.plan` (sizes and jobs), :mod:`~flex_analysis.study.findings` (the
conclusions), :mod:`~flex_analysis.study.writer` (study.json, study.md,
:func:`rebuild_report`); :func:`study` itself is here, and ``flex_analysis.study``
re-exports the public names of them all.

study.json (schema_version 1)
-----------------------------
Units are SI (rad, rad/s, m, N m, s, 1/s) and in the key names of the metrics; JSON null
stands for NaN / not defined. Top-level keys:

``schema_version`` : int
    1.
``meta`` : object
    ``quick``, ``jobs`` (jobs that ran at once: local processes or Dask worker threads),
    ``n_jobs``, ``started`` (ISO time), ``wall_s``, ``sizes`` (the
    plan: run lengths, seeds, grids, configurations per part), ``dt_s``, ``t_d_s``,
    ``baseline`` (its configuration), ``decay_segment_s``, ``decay_min_segments``.
``errors`` : list of {``job``, ``error``}
    Jobs or figures that failed (a failed job is reported, never silently dropped).
``design`` : {weight set: table}
    For 'paper' (faithful), 'paper_all_states', 'paper_physical' (literal), 'tuned':
    :func:`flex_fast_hinf.design.design_table` (``weights``, ``mu``, ``epsilon``, ``rows``
    per θ̄2 with ``gamma_opt``, ``gamma``, ``hinf_norm``, ``n_measured``,
    ``modes_design_full`` / ``modes_design_applied`` / ``modes_plant_applied`` (the
    oscillatory closed-loop modes: ``omega_n_rad_s``, ``zeta``, ...), ``min_zeta_*``,
    ``stable_*``, or ``error`` where no γ is admissible).
``mapping_check`` : object
    :func:`mapping_check`: ``gamma_opt_fast_time``, ``gamma_opt_physical_time``,
    ``K_plant_states_rel_diff``, ``poles_rel_diff``, ``norm_fast_time``, ``norm_mapped``,
    ``norm_physical_design``, ``mu``, ``epsilon``, ``theta2_rad``.
``sensor`` : object
    :func:`sensor_margins` (``rows`` per fast set × feedback: ``K_limit_continuous``,
    ``K_limit_sampled`` [N m s/rad], and for the paper's and the tuned gain
    ``*_continuous_max_re_per_s``, ``*_sampled_radius``, ``*_sampled_growth_per_s``,
    ``*_h_limit_s``, ``*_K_h_over_J``, ``*_K_h_over_M``), plus ``curves``
    (:func:`sensor_curves`) and ``divergence_runs.rows`` (paper gains at several periods:
    ``feedback``, ``h_s``, ``hinf``, ``outcome``, ``cause``, ``t_event_s``, ``t_end_s``).
``slow_poles`` : {config: object}
    Slowest closed-loop pole at the final posture (``omega_n_rad_s``, ``zeta``,
    ``decay_per_s``, ``period_s``), ``max_re_per_s``, ``sampled_radius``,
    ``sampled_growth_per_s`` and ``posture_scan`` (per θ2: ``max_re_per_s``, ``at_rad_s``,
    ``sampled_radius``).
``configs`` : {name: Config fields}
    Every configuration run (``slow``, ``fast``, ``gains``, ``hinf``, ``feedback``,
    ``seeded``, ``slow_options``, ``dt``, ``label``).
``baseline_metrics`` : object
    :func:`flex_analysis.metrics.metrics` of the SCLC run (12 s);
    ``baseline_metrics_short`` the same over the paper-rotor run's length.
``claims`` : {config: table}
    ``label``, ``n_runs``, ``outcomes`` (per seed: ``seed``, ``outcome``, ``cause``,
    ``t_event_s``), ``n_holds``, ``n_applicable`` and ``claims``: per claim ``id``
    ('tracking', 'deflection', 'mode1', 'mode2', 'tip', 'torque'), ``claim``, ``rule``,
    ``applicable``, ``holds`` (in every seed), ``holds_in`` ("k/n" seeds), ``numbers``
    (text, first seed), ``deciding`` ({metric key: {``config``: {min, median, max, n}
    over seeds, ``baseline``: value}}).
``config_metrics`` : {config: {metric key: {min, median, max, n}}}
    The main metrics of each configuration over its seeds.
``decay_compare`` : {config: [per run: e{i}_half_window_4_6_per_s,
    e{i}_half_window_4_12_per_s, e{i}_envelope_4_end_per_s]}
``learning`` : object
    ``configs`` ({config: spreads of ``fhat{i}_share``, ``fhat{i}_share_after_td``,
    ``w_norm_final``, ``w_norm_max``, ``v_norm_final``, ``v_norm_initial``,
    ``z_norm_max``, and ``v_norm_change``}), ``hidden_units`` ({``v0_zero``,
    ``v0_random``}: ``hidden_spread``, ``w_norm``, ``v_norm``).
``lr_sweep`` : object
    ``rows`` per rate (``F`` = ``G``, ``n``, ``n_diverged``, ``causes``, spreads of
    ``e{i}_rms_rad``, ``e{i}_rms_after_td_rad``, ``fhat{i}_share``, ``w_norm_final``,
    ``u1_rms_Nm``), ``largest_stable_F``, ``smallest_diverging_F``.
``trials`` : object
    ``spec`` (``repeat``, ``t_move``, ``t_hold``) and ``controllers``: per configuration
    ``trials`` (``trial``, ``complete``, ``e{i}_rms_rad``, ``e{i}_rms_hold_rad``,
    ``w_norm_end``, ``v_norm_end``, ``fhat_share``), ``e{i}_first_rad``,
    ``e{i}_last_rad``, ``e{i}_change_pct``, ``outcome``.
``tradeoff`` : object
    ``curves`` ({controller: [``gain``, ``value``, ``outcome``, ``e_rms_rad``,
    ``e_rms_after_td_rad``, ``residual_vibration_m``, ``delta_offman_rms_rad``,
    ``u_rms_Nm``]}; joint/link pairs combined as sqrt((a² + b²)/2)),
    ``baseline_u_rms_Nm`` and ``{controller}_e_rms_at_baseline_effort_rad``,
    ``{controller}_residual_at_baseline_effort_m`` (interpolated at SCLC's nominal effort).
``monte_carlo`` : object
    ``n_draws``, ``ranges``, ``draws`` (the plants), ``draws_by`` ({controller: the draws
    it ran: n_draws, or fewer for an ablation}), ``diverged`` ({controller: count}),
    ``metrics`` ({controller: {metric: {``values`` per draw, ``quartiles`` [min, q1,
    median, q3, max]}}}), ``paired_by`` ({configuration: {metric: ...}} against SCLC),
    ``paired`` (that of 'tuned': {metric: ``n``, ``snhc_better_fraction``,
    ``median_ratio``}), ``convergence`` (``n``: numbers of draws on a 1-2-5 grid up to
    ``n_draws``; ``median``: {controller: {metric: the median over the first n draws, None
    beyond its draws}}).
``scenarios`` : {scenario: {controller: row}}
    'nominal', 'torque_limit', 'sensor_noise', 'delay_1' (:data:`SCENARIOS`): ``outcome``,
    ``cause``, ``t_event_s`` and main metrics.
``mechanism`` : object
    Why learning fails across trials: ``spec`` (the trials), ``configs`` (per ablation of
    :data:`MECHANISM`: ``label``, ``outcome``, ``cause``, ``t_event_s``,
    ``oscillation_rad_s`` (the growing oscillation before the end) and ``trials``: per
    trial the rows of ``trials`` plus the network probe ``w_norm_end``, ``w_norm_max``,
    ``v_change_end`` (‖V̂ − V̂(0)‖), ``v_change_max``, ``hidden_spread_mean``,
    ``nn_velocity_gain_max`` (max |∂f̂/∂ė| [N m s/rad])), and ``integral_action``
    (:func:`~flex_analysis.study.linear.integral_action`: per loop and K_I the largest
    Re λ of the slow poles).
``sets`` : {set name: object}
    The targets of each named set (:data:`SETS`), each with ``met``:
    ``claims`` (``per_seed_holds``, ``holds_in``, ``seeds``), ``rms_6s`` (spreads of
    ``e{i}_rms_rad`` over the seeds, ``sclc``), ``trials`` (``spec``, per trial RMS e,
    norms and probe, ``e{i}_first_rad``, ``e{i}_last_rad``, ``w_norm_max``,
    ``v_change_max``, ``w_bound``, ``v_bound`` (the proven bounds), ``within_bound``,
    ``w_trend_rel_per_trial``, ``v_trend_rel_per_trial`` over the last 10, ``no_trend``),
    ``monte_carlo`` (``n_draws``, ``better_fraction``, ``diverged``, ``diverged_sclc``,
    ``median_ratio``, ``worst_ratio``), ``delay_measurement`` and ``delay_command``
    (``rows`` per delay in periods and ``sclc``: ``outcome``, ``e{i}_rms_rad``,
    ``e{i}_ratio`` to no delay), ``period_2ms`` (``rows`` per 'measurement_d' /
    'command_d': the same, the ratio to the 1 ms run), ``margins``
    (:func:`~flex_analysis.study.linear.set_margins`), ``targets`` ({key: bool}) and
    ``target_text``.
``conclusions`` : list of str
    Sentences generated from the numbers above (:func:`conclusions`).
``figures`` : list of str
    File names of the figures in the output folder.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import time
from pathlib import Path

from .configs import CONFIGS, MECHANISM, SETS, Config, make_stack
from .learning import lr_sweep, repeated_trials
from .linear import continuous_poles, discrete_eigs, linearise_loop, sensor_margins, slowest_pole
from .montecarlo import SCENARIOS, monte_carlo
from .plan import _plan, _sizes
from .runs import run_case
from .trajectories import QuinticReference, RepeatedTrajectory
from .writer import SCHEMA_VERSION, _log, _report, rebuild_report

# isort: split
# The rest of the old flex_analysis.study namespace, re-exported: the other public names of
# the submodules, the report names it imported, and the private names the tests use.
from ..claims import check_claims  # noqa: F401
from ..compare import Progress, to_jsonable  # noqa: F401
from ..metrics import DECAY_MIN_SEGMENTS, T_D, metrics  # noqa: F401
from .configs import BASELINE, DT, PAPER_EFFECTIVE_GAIN, PAPER_ROTOR, _by_name  # noqa: F401
from .findings import conclusions  # noqa: F401
from .linear import (  # noqa: F401
    _effective_gain,
    _gain_limit,
    _period_limit,
    mapping_check,
    sensor_curves,
)
from .montecarlo import MC_METRICS, MC_RANGES, mc_draw  # noqa: F401
from .runs import _job  # noqa: F401
from .tables import _claims_table  # noqa: F401
from .trajectories import _Ref  # noqa: F401

__all__ = [
    "CONFIGS",
    "MECHANISM",
    "SETS",
    "SCHEMA_VERSION",
    "Config",
    "QuinticReference",
    "RepeatedTrajectory",
    "continuous_poles",
    "discrete_eigs",
    "linearise_loop",
    "lr_sweep",
    "make_stack",
    "monte_carlo",
    "rebuild_report",
    "repeated_trials",
    "run_case",
    "sensor_margins",
    "slowest_pole",
    "study",
]


# The entry point reads _sizes and SCENARIOS from this namespace: what a caller
# (or a test) patches on flex_analysis.study is what the study runs.
def study(out_dir, quick: bool = False, jobs: int | None = os.cpu_count(),
          progress: bool = True, *, scheduler: str | None = None, cache=True,
          runner=None, sizes: dict | None = None, figures: bool = True) -> dict:
    """Run the whole study and write ``study.json``, ``study.md`` and the figures.

    Parameters
    ----------
    out_dir : path
        Created if missing.
    quick : bool
        A reduced plan (one seed, fewer configurations, draws, gains, trials and shorter
        auxiliary runs; a few minutes on 2 cores) with the same schema.
    jobs : int
        Local worker processes (``ProcessPoolExecutor``; ≤ 1 runs in this process).
    progress : bool
        Progress on stderr.
    scheduler : str, optional
        Run on Dask instead: ``tcp://HOST:PORT`` (a running scheduler) or ``local:N`` (a
        LocalCluster of N processes); see :mod:`flex_analysis.jobs`.
    cache : bool or path
        The result cache: True ``out_dir/cache``, a folder, or False (run everything, store
        nothing). A rerun or a resumed study runs only the jobs missing there.
    runner : flex_analysis.jobs.Runner, optional
        Run on this runner instead (``jobs``, ``scheduler`` and ``cache`` are then its own;
        it stays open).
    sizes : dict, optional
        Entries replacing those of the plan's sizes (:func:`_sizes`; for tests).
    figures : bool
        Draw the figures (default). Without them study.json and study.md are the same but
        for their ``figures`` list; ``rebuild_report(out_dir)`` draws them later from
        study_raw.pkl.

    Returns
    -------
    dict
        The content of study.json (JSON-ready; schema in the module docstring).
    """
    from ..jobs import format_estimate, make_runner
    from .runs import _failure, _note, _run_any

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    P = _sizes(quick)
    P.update(sizes or {})
    plan = _plan(P, SCENARIOS)
    own = runner is None
    runner = make_runner(out_dir, jobs, scheduler, cache, progress) if own else runner
    with runner if own else contextlib.nullcontext(runner):
        est = runner.estimate(_run_any, plan)
        _log(format_estimate("study", est, f" ({'quick' if quick else 'full'} plan)"),
             progress)
        results = runner.map(_run_any, plan, label="study", name=lambda job, res: _note(res),
                             failure=_failure, progress=progress)
        workers = est["workers"]
    with open(out_dir / "study_raw.pkl", "wb") as fh:  # the runs, before any processing
        pickle.dump(dict(quick=quick, jobs=workers, sizes=P, plan=plan, results=results,
                         wall_s=time.perf_counter() - t0), fh)
    return _report(out_dir, quick, workers, P, plan, results, t0, progress, figures)
