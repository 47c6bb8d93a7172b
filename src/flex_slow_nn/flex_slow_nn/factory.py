"""Named slow-controller sets shared by the node and the offline closed loop, and the
slow loop's choice of sensor (link angle θ or rotor angle α)."""

from __future__ import annotations

import dataclasses

import numpy as np

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.singular import SingularPerturbation

from .core import DEFAULT_V_INIT, ComputedTorqueController, NNController, NNGains
from .residual import ResidualGains, ResidualNNController

__all__ = ["FEEDBACK", "NN_GAIN_SETS", "TUNED_NN_GAINS", "SensorView", "make_slow_controller",
           "nn_gains"]

#: The named slow sets: the paper's NN, our tuned NN, and the residual NN on the nominal
#: inverse dynamics (:mod:`flex_slow_nn.residual`).
NN_GAIN_SETS = ("paper", "tuned", "residual")

#: What the slow loop closes on (both are θ̄ to O(μ)): the link angle θ or the rotor angle α.
FEEDBACK = ("link", "rotor")

#: Our tuned NN set (docs/PARAMETER_SETS.md has the evidence behind it). The paper's
#: set is :class:`NNGains`' defaults. K_z and Z_M are cut so that the gain on e_f
#: (≈ 2.5 N m s/rad) stays below the limit of the non-collocated loop on θ (2.45-3.9
#: N m s/rad, docs/STUDY.md section 2; the paper's 752.5 is unstable at any period). The
#: learning rates trade tracking during the motion against drift afterwards (peak |e|
#: [mrad] in 0-4 / 4-6 / 6-8 s, 8 s runs):
#: F = G = 12: 4.0 / 8.0 / 60 (grows), F = G = 4: 8.5 / 12 / 10.5 (bounded, not decaying),
#: F = G = 1: 19.5 / 16 / 7.5 (decays). K_D = 5, Λ = 3 diverges. Leakage κ up to 1 does not
#: stop the growth at F = 12. V̂(0) is random (seed 0 unless a seed is given, standard
#: deviation ``DEFAULT_V_INIT`` = 0.5): with V̂(0) = 0 the ten hidden units stay one neuron
#: (docs/STUDY.md, "Does the NN learn").
TUNED_NN_GAINS = dict(K_D=(2.5, 2.5), K_z=(0.01, 0.01), Lambda=(1.5, 1.5), Z_M=1.0,
                      F=1.0, G=1.0, v_init=DEFAULT_V_INIT)

#: SCLC slow bandwidth ω_n [rad/s] (our choice: the paper gives none; below the first
#: flexible frequency of the arm, 13.6 rad/s with the rotors free).
SCLC_OMEGA_N = 4.0


def nn_gains(gains: str) -> NNGains | ResidualGains:
    """Gains of the named set: :class:`NNGains` for 'paper' and 'tuned',
    :class:`~flex_slow_nn.residual.ResidualGains` for 'residual'."""
    if gains == "paper":
        return NNGains()
    if gains == "tuned":
        return NNGains(**TUNED_NN_GAINS)
    if gains == "residual":
        return ResidualGains()
    raise ValueError(f"gains: expected one of {', '.join(NN_GAIN_SETS)}, got {gains!r}")


class SensorView:
    """The measured slow state a slow controller sees: ``theta``/``theta_dot`` are the link
    angles [rad, rad/s] (``feedback='link'``) or the rotor angles α, α̇ (``'rotor'``);
    ``alpha_dot`` is the rotor rate α̇ [rad/s] in both (the ``residual`` set's inner rate
    loop reads it).

    Closed on θ the loop is non-collocated through the joint spring; closed on α it is
    collocated with the motor torque (docs/STUDY.md, "Sensor choice").
    """

    __slots__ = ("theta", "theta_dot", "alpha_dot", "t")

    def __init__(self, state, feedback: str = "link"):
        if feedback == "link":
            self.theta, self.theta_dot = state.theta, state.theta_dot
        elif feedback == "rotor":
            self.theta, self.theta_dot = state.alpha, state.alpha_dot
        else:
            raise ValueError(f"feedback: expected 'link' or 'rotor', got {feedback!r}")
        self.alpha_dot = state.alpha_dot
        self.t = state.t


class _SlowModel:
    """Slow model M11(θ, 0) + J and f1(θ, θ̇) of an arm (the computed-torque controller's
    model): from the compiled plant when numba is available (one kernel call gives both),
    else :class:`~flex_plant_sim.singular.SingularPerturbation`. Same numbers to rounding."""

    def __init__(self, params: ArmParams):
        model = ArmModel(params)
        self._sp = SingularPerturbation(model)
        self._J = model.J
        self._arm = None
        try:
            from flex_plant_sim.compiled import CompiledArm

            self._arm = CompiledArm(model)
        except Exception:  # noqa: BLE001 - numba missing or broken: the numpy model
            self._arm = None
        self._x = np.zeros(model.nx)
        self._half = model.nx // 2

    def _mb(self, theta, theta_dot):
        x = self._x
        x[0], x[1] = theta[0], theta[1]
        x[self._half], x[self._half + 1] = theta_dot[0], theta_dot[1]
        return self._arm.mass_bias(x)

    def slow_mass(self, theta):
        """M11(θ, 0) + J [kg m²] (M does not depend on the rates)."""
        if self._arm is None:
            return self._sp.slow_mass(theta)
        return self._mb(theta, (0.0, 0.0))[0][:2, :2] + self._J

    def slow_bias(self, theta, theta_dot):
        """f1(θ, θ̇) [N m]."""
        if self._arm is None:
            return self._sp.slow_bias(theta, theta_dot)
        return self._mb(theta, theta_dot)[1][:2].copy()

    @property
    def slow_terms(self):
        """``slow_terms(theta, theta_dot) -> (M11(θ, 0) + J, f1(θ, θ̇))`` in one compiled call
        (:func:`flex_plant_sim.compiled.slow_terms`), or None without the compiled plant."""
        return None if self._arm is None else self._arm.slow_terms


def make_slow_controller(kind: str, gains: str, params: ArmParams, **options):
    """Build the slow controller: 'nn' (SNHC), 'computed_torque' (SCLC) or 'pd' (the NN's
    PD + robust term with the network off).

    Parameters
    ----------
    kind : {'nn', 'computed_torque', 'pd'}
    gains : {'paper', 'tuned', 'residual'}
        NN gain set (the computed-torque controller has one documented set). 'residual'
        builds :class:`~flex_slow_nn.residual.ResidualNNController` on ``params`` (its
        nominal inverse dynamics); with 'pd' it is that controller with the network off
        (F = G = 0, V̂ = 0: the nominal part and the robust term).
    params : ArmParams
        The arm the controller believes in (its slow model uses it with one mode).
    **options
        'nn' / 'pd': ``seed`` and ``v_init`` go to the controller (its V̂(0)); any field of
        the set's gains (:class:`NNGains`: ``K_D``, ``Lambda``, ``F``, ``G``, ``kappa``,
        ...; :class:`ResidualGains`: ``omega_n``, ``rate_mix``, ``F``, ``G``, ``kappa``,
        ...) replaces that gain of the set. 'computed_torque': ``omega_n`` [rad/s]
        replaces :data:`SCLC_OMEGA_N`. Anything else raises TypeError.
    """
    if kind in ("nn", "pd") and gains == "residual":
        g = nn_gains(gains)
        fields = {f.name for f in dataclasses.fields(ResidualGains)}
        ctor = {k: options.pop(k) for k in ("seed", "v_init") if k in options}
        unknown = set(options) - fields
        if unknown:
            raise TypeError(f"make_slow_controller({kind!r}, 'residual'): unknown option(s) "
                            f"{sorted(unknown)}")
        g = dataclasses.replace(g, **options)
        if kind == "pd":
            g = dataclasses.replace(g, F=0.0, G=0.0, v_init=0.0)
            ctor = {k: v for k, v in ctor.items() if k == "seed"}
        return ResidualNNController(params, g, **ctor)
    if kind in ("nn", "pd"):
        g = nn_gains(gains)
        fields = {f.name for f in dataclasses.fields(NNGains)}
        ctor = {k: options.pop(k) for k in ("seed", "v_init") if k in options}
        unknown = set(options) - fields
        if unknown:
            raise TypeError(f"make_slow_controller({kind!r}): unknown option(s) "
                            f"{sorted(unknown)}")
        g = dataclasses.replace(g, **options)
        if kind == "pd":
            # The network never learns and starts (and stays) at zero: f̂ = 0.
            g = dataclasses.replace(g, F=0.0, G=0.0, v_init=0.0)
            ctor = {}
        return NNController(g, **ctor)
    if kind == "computed_torque":
        omega_n = options.pop("omega_n", SCLC_OMEGA_N)
        if options:
            raise TypeError(f"make_slow_controller('computed_torque'): unknown option(s) "
                            f"{sorted(options)}")
        return ComputedTorqueController(_SlowModel(params), omega_n=omega_n)
    raise ValueError(f"slow controller kind: expected 'nn', 'computed_torque' or 'pd', got "
                     f"{kind!r}")
