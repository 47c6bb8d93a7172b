"""The plan of the study: its sizes (the full or the quick plan, :func:`_sizes`) and every
job it runs (:func:`_plan`: analyses, divergence runs, claims, learning rates, trials,
trade-off, Monte Carlo, scenarios), each with its cost, section and key."""

from __future__ import annotations

import dataclasses
import math

from flex_plant_sim.params import ArmParams

from ..metrics import T_D
from .configs import CONFIGS, DT, MECHANISM, SETS, _by_name
from .estimates import _estimate_jobs
from .montecarlo import SCENARIOS, mc_draw
from .runs import _analysis_job, _job
from .sets import SET_DELAYS


def _sizes(quick: bool) -> dict:
    """Run lengths [s], seeds, grids and which configurations each part uses."""
    # The Monte Carlo runs every plant with mc_configs and the first mc_ablations[name]
    # plants with each ablation: the residual set without its network is a paired
    # comparison on the same plants (200 of them, as docs/STUDY.md section 10 ran it).
    sets = dict(sets=tuple(SETS), set_s=6.0, set_delays=SET_DELAYS,
                mc_configs=("tuned", "sclc", *SETS.values()),
                mc_ablations={"residual_nn_off": 200})
    if quick:
        return dict(sets, set_seeds=(0,), est_seeds=(0,), est_mc_draws=2,
                    set_trials=dict(repeat=3, t_move=T_D, t_hold=1.0),
                    mech_trials=dict(repeat=3, t_move=T_D, t_hold=1.0),
                    mech_configs=("mech_base", "mech_G0", "mech_lqr"),
                    mech_theta2=(0.0,),
                    claims_s=12.0, seeds=1, claims=("paper", "tuned", "ct_hinf_paper",
                                                    *SETS.values()),
                    lr_rates=(1.0, 300.0), lr_seeds=(0,), lr_s=4.0,
                    trials=dict(repeat=2, t_move=3.0, t_hold=0.5), trial_configs=("tuned",),
                    tradeoff_s=4.0, omega_n=(2.0, 4.0, 8.0), K_D=(1.0, 3.5), K_D_rotor=(),
                    mc_draws=2, mc_s=5.0, scen_s=2.0, paper_rotor_s=0.1, n_grid=3,
                    div_s=0.1, sensor_fast=("paper",), pole_scan=(0.0, math.pi / 6,
                                                                   math.pi / 2))
    return dict(sets, set_seeds=(0, 1, 2, 3, 4), est_seeds=(0, 1, 2, 3, 4), est_mc_draws=200,
                set_trials=dict(repeat=20, t_move=T_D, t_hold=1.0),
                mech_trials=dict(repeat=4, t_move=T_D, t_hold=1.0),
                mech_configs=tuple(c.name for c in MECHANISM),
                mech_theta2=(0.0, math.pi / 6),
                claims_s=12.0, seeds=5, claims=tuple(c.name for c in CONFIGS),
                lr_rates=(0.3, 1.0, 3.0, 10.0, 20.0, 30.0, 50.0, 100.0, 300.0, 600.0,
                          1000.0),
                lr_seeds=(0, 1, 2, 3, 4),
                lr_s=8.0, trials=dict(repeat=10, t_move=T_D, t_hold=1.0),
                trial_configs=("sclc", "tuned_v0_zero", "tuned", "tuned_f100"),
                tradeoff_s=8.0, omega_n=(1.5, 2.0, 3.0, 4.0, 6.0, 8.0),
                K_D=(0.5, 1.0, 1.5, 2.5, 3.0, 3.5), K_D_rotor=(0.5, 1.0, 2.5, 5.0, 10.0, 20.0),
                mc_draws=1000, mc_s=6.0, scen_s=8.0, paper_rotor_s=12.0, n_grid=13, div_s=0.3,
                sensor_fast=("paper", "tuned"),
                pole_scan=tuple(k * math.pi / 6 for k in range(7)))


def _plan(P: dict, scenarios: dict | None = None) -> list[dict]:
    """Every job of a study of sizes ``P`` (:func:`_sizes`); ``scenarios``
    defaults to :data:`~flex_analysis.study.montecarlo.SCENARIOS`."""
    scenarios = SCENARIOS if scenarios is None else scenarios
    cfg = _by_name()
    jobs: list[dict] = []
    norms = ["e", "w_norm", "v_norm", "f_hat", "u_bar", "u"]
    # analyses (cost in control periods of the compiled loop, ~20 µs: what each took)
    for g in ("paper", "paper_all_states", "paper_physical", "tuned"):
        jobs.append(_analysis_job("design", f"design_{g}", gains=g, n_grid=P["n_grid"]) |
                    dict(cost=50000 * P["n_grid"] / 13, section="design", key=g))
    jobs.append(_analysis_job("mapping_check", "mapping") | dict(cost=8000, section="mapping"))
    jobs.append(_analysis_job("sensor_margins", "sensor", fast_sets=P["sensor_fast"])
                | dict(cost=120000 * len(P["sensor_fast"]), section="sensor"))
    jobs.append(_analysis_job("sensor_curves", "sensor_curves") | dict(cost=12000,
                                                                       section="curves"))
    pole_names = [n for n in (*P["claims"], "sclc") if n not in ("paper", "paper_all_states")]
    jobs.append(_analysis_job("config_poles", "poles", names=pole_names,
                              scan=P["pole_scan"])
                | dict(cost=7000 * len(pole_names) * len(P["pole_scan"]), section="poles"))
    # divergence timing of the paper's gains at several periods (faithful H∞, and the
    # literal physical-time one the audit ran)
    for fast in ("paper", "paper_physical"):
        for fb, hs in (("link", (1e-3, 1e-4, 1e-5)), ("rotor", (1e-3, 1e-4))):
            for h in hs:
                c = cfg["paper"].with_(name=f"paper_{fb}_{fast}_h{h:g}", feedback=fb, dt=h,
                                       hinf=fast)
                jobs.append(_job(c, P["div_s"], cost=P["div_s"] / h / 20,
                                 section="divergence", key=(fb, h, fast)))
    # claims
    for name in (*P["claims"], "sclc"):
        c = cfg[name]
        seeds = range(P["seeds"]) if c.seeded else (None,)
        for sd in seeds:
            keep = norms if (sd in (None, 0)) else ["e"]
            jobs.append(_job(c, P["claims_s"], seed=sd, cost=P["claims_s"] / c.dt,
                             section="claims", key=name, series=keep, every=10,
                             decay_compare=True))
    jobs.append(_job(cfg["sclc"], P["paper_rotor_s"], cost=P["paper_rotor_s"] / DT,
                     section="claims_short", key="sclc", tag="short"))
    pr = cfg["paper_rotor_20us"]
    jobs.append(_job(pr, P["paper_rotor_s"], cost=P["paper_rotor_s"] / pr.dt,
                     section="claims_short", key=pr.name, series=["e"], every=50))
    # learning-rate sweep
    for r in P["lr_rates"]:
        for sd in P["lr_seeds"]:
            jobs.append(_job(cfg["tuned"], P["lr_s"], seed=sd, cost=P["lr_s"] / DT,
                             slow_options=dict(F=r, G=r), section="lr", key=r,
                             tag=f"F{r:g}", series=norms if sd == 0 else None, every=10))
    # repeated trials
    tr = P["trials"]
    t_trials = tr["repeat"] * 2 * (tr["t_move"] + tr["t_hold"])
    for name in P["trial_configs"]:
        jobs.append(_job(cfg[name], t_trials, seed=0, trajectory=tr, trials=True,
                         cost=t_trials / DT, section="trials", key=name, tag="trials",
                         series=["w_norm", "v_norm"], every=100))
    # equal-effort trade-off
    for w in P["omega_n"]:
        jobs.append(_job(cfg["sclc"], P["tradeoff_s"], slow_options=dict(omega_n=w),
                         cost=P["tradeoff_s"] / DT, section="tradeoff",
                         key=("sclc", "omega_n", w), tag=f"wn{w:g}"))
    for base, gains in (("tuned", P["K_D"]), ("rotor", P["K_D_rotor"])):
        for k in gains:
            jobs.append(_job(cfg[base], P["tradeoff_s"], seed=0, slow_options=dict(K_D=k),
                             cost=P["tradeoff_s"] / DT, section="tradeoff",
                             key=(base, "K_D", k), tag=f"KD{k:g}"))
    # Monte Carlo over plant mismatch
    nominal = ArmParams()
    for k in range(P["mc_draws"]):
        plant = mc_draw(k)
        ablations = [n for n, count in (P.get("mc_ablations") or {}).items() if k < count]
        for name in (*P.get("mc_configs", ("tuned", "sclc")), *ablations):
            jobs.append(_job(cfg[name], P["mc_s"], seed=k, params=plant, design_params=nominal,
                             cost=P["mc_s"] / DT, section="mc", key=(name, k), tag=f"mc{k}"))
    # scenarios
    for scen, spec in scenarios.items():
        if scen == "nominal":
            continue
        spec = dict(spec)
        plant = nominal
        if "torque_max" in spec:
            plant = dataclasses.replace(nominal, torque_max=spec.pop("torque_max"))
        for name in ("tuned", "sclc", *P.get("sets", ())):
            jobs.append(_job(cfg[name], P["scen_s"], seed=0, params=plant,
                             design_params=nominal, cost=P["scen_s"] / DT, section="scenario",
                             key=(scen, name), tag=scen, **spec))
    for name in ("tuned", "sclc", *P.get("sets", ())):
        jobs.append(_job(cfg[name], P["scen_s"], seed=0, cost=P["scen_s"] / DT,
                         section="scenario", key=("nominal", name), tag="nominal"))
    jobs += _set_jobs(P, cfg) + _mechanism_jobs(P, cfg)
    if "est_seeds" in P:
        jobs += _estimate_jobs(P)
    return jobs


def _set_jobs(P: dict, cfg: dict) -> list[dict]:
    """The jobs behind study.json ``sets.<name>`` (section 'sets', key (set, kind, detail)):
    6 s runs (seeds), measurement and command delays, the 2 ms period, the repeated
    trials with the network probed, and the linear margins; SCLC beside them."""
    jobs: list[dict] = []
    T = P["set_s"]
    for name in (*P.get("sets", ()), "sclc"):
        c = cfg[SETS.get(name, name)]
        seeds = P["set_seeds"] if c.seeded else (None,)
        for sd in seeds:
            jobs.append(_job(c, T, seed=sd, cost=T / DT, section="sets",
                             key=(name, "nominal", sd), tag=f"set_nominal{sd}"))
        for d in P["set_delays"]:
            for kind, opt in (("measurement", "delay_periods"), ("command", "command_delay")):
                jobs.append(_job(c, T, seed=0, cost=T / DT, section="sets",
                                 key=(name, kind, d), tag=f"set_{kind}{d}", **{opt: d}))
        c2 = c.with_(name=f"{c.name}_2ms", dt=2e-3)
        for kind, opt, ds in (("measurement", "delay_periods", (0, 1, 2)),
                              ("command", "command_delay", (1, 2))):
            for d in ds:
                jobs.append(_job(c2, T, seed=0, cost=T / c2.dt, section="sets",
                                 key=(name, "period_2ms", f"{kind}_{d}"),
                                 tag=f"set_2ms_{kind}{d}", **{opt: d}))
        if name == "sclc":
            continue
        tr = P["set_trials"]
        dur = tr["repeat"] * 2 * (tr["t_move"] + tr["t_hold"])
        jobs.append(_job(c, dur, seed=0, trajectory=tr, trials=True, probe=50,
                         cost=1.2 * dur / DT, section="sets", key=(name, "trials", 0),
                         tag="set_trials", series=["e", "w_norm", "v_norm"], every=20))
        jobs.append(_analysis_job("set_margins", f"set_margins_{name}", config=c.name)
                    | dict(cost=6000, section="sets", key=(name, "margins", 0)))
    return jobs


def _mechanism_jobs(P: dict, cfg: dict) -> list[dict]:
    """Why learning fails across trials (section 'mechanism'): the ablations of
    :data:`~flex_analysis.study.configs.MECHANISM` on repeated trials with the network
    probed, and the integral-action analysis (section 'mechanism_linear')."""
    tr = P["mech_trials"]
    dur = tr["repeat"] * 2 * (tr["t_move"] + tr["t_hold"])
    jobs = [_job(cfg[n], dur, seed=0, trajectory=tr, trials=True, probe=20,
                 cost=1.2 * dur / DT, section="mechanism", key=n, tag="mechanism",
                 series=["e", "w_norm", "v_norm"], every=10)
            for n in P["mech_configs"]]
    jobs.append(_analysis_job("integral_action", "integral_action",
                              theta2s=tuple(P["mech_theta2"]))
                | dict(cost=1500 * len(P["mech_theta2"]), section="mechanism_linear"))
    return jobs
