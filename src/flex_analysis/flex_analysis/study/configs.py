"""The composite controllers of the study (:class:`Config`; :data:`CONFIGS`, each against
:data:`BASELINE`, and :data:`PAPER_ROTOR`) and their closed loops (:func:`make_stack`; a
worker process caches the fast designs)."""

from __future__ import annotations

import dataclasses
import math

from flex_plant_sim.params import ArmParams

from .trajectories import QuinticReference

__all__ = [
    "BASELINE",
    "CONFIGS",
    "DT",
    "MECHANISM",
    "PAPER_EFFECTIVE_GAIN",
    "PAPER_ROTOR",
    "SETS",
    "Config",
    "make_stack",
]


#: Control period of the paper scenario [s].
DT = 1e-3
#: The NN's effective gain on e_f with the paper's values, K_D + K_z Z_M [N m s/rad].
PAPER_EFFECTIVE_GAIN = 2.5 + 15.0 * 50.0


# ==========================================================================================
# configurations
# ==========================================================================================
@dataclasses.dataclass(frozen=True)
class Config:
    """One composite controller of the study.

    Attributes
    ----------
    name : str
        Key in study.json.
    label : str
        Human label.
    slow : {'nn', 'computed_torque', 'pd'}
    fast : {'hinf', 'lqr', 'none'}
    gains : {'paper', 'tuned', 'residual'}
        NN gain set.
    hinf : str
        H∞ weight set for ``fast == 'hinf'``: 'paper' (faithful: fast time, K_m on the 6
        measured states), 'paper_all_states', 'paper_physical' (literal, physical time) or
        'tuned'.
    feedback : {'link', 'rotor'}
        What the slow loop closes on.
    seeded : bool
        The NN starts from a random V̂(0) drawn from the run's seed (False: V̂(0) = 0).
    slow_options : tuple of (key, value)
        Further options of :func:`flex_slow_nn.factory.make_slow_controller`.
    dt : float
        Control period [s].
    sensors : str
        The controllers on estimates from this shipped sensor file
        (:data:`flex_plant_sim.sensors.SHIPPED`: 'quanser', 'motor_link_gauges', ...);
        '' (default): on the true state.
    """

    name: str
    label: str
    slow: str
    fast: str
    gains: str = "tuned"
    hinf: str = "tuned"
    feedback: str = "link"
    seeded: bool = False
    slow_options: tuple = ()
    dt: float = DT
    sensors: str = ""

    def with_(self, **kw) -> Config:
        """A copy with fields replaced."""
        return dataclasses.replace(self, **kw)

    @property
    def uses_nn(self) -> bool:
        """True when the slow part is the learning NN."""
        return self.slow == "nn"


#: The baseline every configuration is compared with: SCLC (computed torque ω_n = 4 rad/s
#: + LQR), 1 ms, link feedback.
BASELINE = Config("sclc", "SCLC: computed torque + LQR", "computed_torque", "lqr")

#: The configurations of the claims tables (each against :data:`BASELINE`).
CONFIGS = (
    Config("paper", "paper-faithful SNHC: paper NN + faithful H∞ (6-state K_m)", "nn", "hinf",
           gains="paper", hinf="paper"),
    Config("paper_all_states", "paper NN + faithful H∞, K_m on all 16 states", "nn", "hinf",
           gains="paper", hinf="paper_all_states"),
    Config("tuned", "tuned SNHC: tuned NN (random V̂(0)) + tuned H∞", "nn", "hinf",
           seeded=True),
    Config("tuned_v0_zero", "tuned SNHC with V̂(0) = 0 (the earlier default)", "nn", "hinf"),
    Config("rotor", "tuned SNHC, slow loop on the rotor angle α", "nn", "hinf",
           feedback="rotor", seeded=True),
    Config("pd_hinf", "ablation PD only (NN off) + tuned H∞", "pd", "hinf"),
    Config("nn_lqr", "ablation NN (tuned, random V̂(0)) + LQR", "nn", "lqr", seeded=True),
    Config("ct_hinf", "ablation computed torque + tuned H∞", "computed_torque", "hinf"),
    Config("ct_hinf_paper", "ablation computed torque + faithful paper H∞",
           "computed_torque", "hinf", hinf="paper"),
    Config("nn_hinf_paper", "ablation NN (tuned, random V̂(0)) + faithful paper H∞", "nn",
           "hinf", hinf="paper", seeded=True),
    Config("ct_lqr", "ablation computed torque + LQR (= the baseline; sanity row)",
           "computed_torque", "lqr"),
    Config("tuned_f100", "tuned SNHC with F = G = 100 (learning rate below its limit)", "nn",
           "hinf", seeded=True, slow_options=(("F", 100.0), ("G", 100.0))),
    Config("residual", "residual SNHC: NN on the nominal inverse dynamics (reference inputs, "
           "rotor-rate inner loop) + faithful paper H∞", "nn", "hinf", gains="residual",
           hinf="paper", seeded=True),
    Config("residual_nn_off", "ablation residual set with the NN off (nominal inverse "
           "dynamics + robust term) + faithful paper H∞", "pd", "hinf", gains="residual",
           hinf="paper"),
    Config("residual_link_rate", "ablation residual set with the rate on θ̇ only (β = 0)",
           "nn", "hinf", gains="residual", hinf="paper", seeded=True,
           slow_options=(("rate_mix", 0.0),)),
)

#: The named sets of the residual set's targets (study.json ``sets.<name>``): name -> its
#: configuration in :data:`CONFIGS`.
SETS = {"residual": "residual"}

_F100 = (("F", 100.0), ("G", 100.0))
#: Why learning fails across trials: the tuned SNHC with F = G = 100 and one piece changed
#: at a time (repeated trials; docs/STUDY.md section 10).
MECHANISM = (
    Config("mech_base", "tuned SNHC, F = G = 100 (tuned H∞)", "nn", "hinf", seeded=True,
           slow_options=_F100),
    Config("mech_G0", "… hidden layer frozen (G = 0)", "nn", "hinf", seeded=True,
           slow_options=(("F", 100.0), ("G", 0.0))),
    Config("mech_v0_zero", "… V̂(0) = 0 (one neuron: a pure integral on e_f)", "nn", "hinf",
           slow_options=_F100),
    Config("mech_Kz_off", "… robust term off (K_z = 1e-9)", "nn", "hinf", seeded=True,
           slow_options=(*_F100, ("K_z", 1e-9))),
    Config("mech_kappa1", "… leakage κ = 1", "nn", "hinf", seeded=True,
           slow_options=(*_F100, ("kappa", 1.0))),
    Config("mech_no_theta_d", "… no absolute θ_d in the NN input", "nn", "hinf", seeded=True,
           slow_options=(*_F100, ("inputs", "no_theta_d"))),
    Config("mech_rotor", "… slow loop on the rotor angle α (collocated)", "nn", "hinf",
           feedback="rotor", seeded=True, slow_options=_F100),
    Config("mech_lqr", "… fast part LQR", "nn", "lqr", seeded=True, slow_options=_F100),
    Config("mech_no_fast", "… no fast part", "nn", "none", seeded=True, slow_options=_F100),
    Config("mech_hinf_paper", "… fast part the faithful paper H∞", "nn", "hinf",
           hinf="paper", seeded=True, slow_options=_F100),
)

#: The paper's gains closed on the rotor angle at a sample period inside its sampled-data
#: limit (2 J / K ≈ 53 µs): h = 20 µs.
PAPER_ROTOR = Config("paper_rotor_20us", "paper NN on the rotor angle + faithful H∞, "
                     "h = 20 µs", "nn", "hinf", gains="paper", hinf="paper",
                     feedback="rotor", dt=2e-5)


def _by_name():
    extra = (BASELINE, PAPER_ROTOR)
    return {c.name: c for c in (*CONFIGS, *MECHANISM, *extra)}


# ==========================================================================================
# stacks (one worker process caches the controller designs)
# ==========================================================================================
_FAST_CACHE: dict = {}


def _hinf_weights(name: str):
    from flex_fast_hinf.design import HinfWeights

    makers = {"paper": HinfWeights.paper, "paper_all_states": HinfWeights.paper_all_states,
              "paper_physical": HinfWeights.paper_physical, "tuned": HinfWeights.tuned}
    if name not in makers:
        raise ValueError(f"hinf: expected one of {sorted(makers)}, got {name!r}")
    return makers[name]()


def _fast_controller(config: Config, design: ArmParams):
    """The fast controller of ``config`` for the nominal ``design`` arm (cached)."""
    from flex_fast_hinf.core import make_fast_controller

    key = (config.fast, config.hinf if config.fast == "hinf" else "",
           tuple(sorted(design.to_dict().items())))
    if key not in _FAST_CACHE:
        gains = _hinf_weights(config.hinf) if config.fast == "hinf" else "tuned"
        _FAST_CACHE[key] = make_fast_controller(config.fast, gains, design)
    c = _FAST_CACHE[key]
    c.reset()
    return c


def make_stack(config: Config, seed: int | None = None, params: ArmParams | None = None,
               design_params: ArmParams | None = None, trajectory=None,
               stop_on_saturation: bool = True, substeps: int | None = None,
               slow_options: dict | None = None):
    """The :class:`~flex_chain.closed_loop.Stack` of ``config``.

    Parameters
    ----------
    config : Config
    seed : int, optional
        Seed of V̂(0) for seeded NN configurations (default 0).
    params, design_params : ArmParams, optional
        The plant and what the controllers believe (default: Table I for both).
    trajectory : object, optional
        ``sample(t)``; default :class:`QuinticReference` (the paper scenario).
    stop_on_saturation : bool
        False: commands beyond the motor limit are saturated, not a stop.
    substeps : int, optional
        RK4 substeps per period (default 4 at 1 ms, the fewest stable ones for shorter).
    slow_options : dict, optional
        More options of the slow controller (e.g. ``F``, ``G``, ``K_D``, ``omega_n``).
    """
    from flex_chain.closed_loop import build_stack

    params = params if params is not None else ArmParams()
    design = design_params if design_params is not None else ArmParams(modes=params.modes)
    design = dataclasses.replace(design, modes=params.modes)
    opts = dict(config.slow_options)
    opts.update(slow_options or {})
    if config.uses_nn and config.seeded:
        opts.setdefault("seed", 0 if seed is None else int(seed))
    elif config.slow in ("nn", "pd"):
        opts.setdefault("v_init", 0.0)
    if substeps is None:
        substeps = 4 if config.dt >= 1e-3 else max(1, math.ceil(4 * config.dt / 1e-3))
    stack = build_stack("snhc", config.gains, params=params, design_params=design,
                        substeps=substeps, slow=config.slow, fast="none",
                        feedback=config.feedback, stop_on_saturation=stop_on_saturation,
                        slow_options=opts, trajectory=trajectory or QuinticReference())
    stack.fast = _fast_controller(config, design)
    stack.controller = config.name
    if config.sensors:  # the same estimator for every configuration: on the design arm
        from flex_chain.estimation import Estimation
        from flex_plant_sim.sensors import shipped_sensor_file

        stack.estimation = Estimation(stack.sim.model, _design_model(design),
                                      shipped_sensor_file(config.sensors), config.dt)
    return stack


_MODEL_CACHE: dict = {}


def _design_model(design: ArmParams):
    """The controllers' arm model (cached per worker: its clamped-mass modes take ms)."""
    from flex_plant_sim.model import ArmModel

    key = tuple(sorted(design.to_dict().items()))
    if key not in _MODEL_CACHE:
        _MODEL_CACHE[key] = ArmModel(design)
    return _MODEL_CACHE[key]
