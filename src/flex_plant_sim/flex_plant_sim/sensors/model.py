"""What a real arm measures: encoders, base strain gauges, tip accelerometers (ROS-free).

A sensor file (YAML, :func:`load_sensors`) configures the channels; :class:`SensorModel`
turns a plant state into the sensor vector y and gives the linear measurement map and the
noise covariance the state estimator needs.

Channels, in this order (only the enabled ones; the names are plain strings usable as
``sensor_msgs/JointState`` names, value in ``position``):

==========================  ==========================================  ===============
name                        measures                                    unit
==========================  ==========================================  ===============
``joint<i>_motor_encoder``  rotor angle α_i, joint side                 rad
``joint<i>_link_encoder``   link (hub) angle θ_i                        rad
``link<i>_strain``          gain · bending strain at the link's root    gain · strain
                            + bias
``link<i>_tip_accel``       gain · tip acceleration normal to the       gain · m/s²
                            deformed link + bias
==========================  ==========================================  ===============

Sensor laws (SI units):

- Encoders count ``counts`` per revolution of their shaft, which turns ``gear`` times the
  joint-side angle: the joint-side resolution is 2π / (counts · gear). The reading is the
  angle rounded to the nearest count (error uniform in ±step/2), plus optional white noise.
- Strain gauge at x = 0 of link i: ε_i = h Σ_j φ_ij''(0) q_ij (h the half-thickness of
  the link, φ'' the curvature of the clamped-mass shapes per unit q), read as
  gain · ε_i + bias + white noise (std ``noise`` in strain units, or ``noise_fraction`` of
  ``reference_strain``), optionally rounded to an ADC ``quantum`` (output units).
- Tip accelerometer of link i: the inertial acceleration of the link's tip point (link 2:
  the payload) along the normal of the deformed link at its tip (no gravity: the arm moves
  in a horizontal plane), from the state and its derivative ẋ (the model's accelerations),
  read as gain · a_n + bias + white noise [m/s²], optionally quantised.

The measurement is the same rule for every channel: y = Q(s + bias + n), with s the
(gained) physical signal, n white Gaussian noise and Q the rounding to the channel's
step (no rounding when the step is 0). Noise draws come from a numpy Generator seeded by
the file's ``seed`` (:meth:`SensorModel.rng`), one standard normal per channel and sample,
so a run is reproducible.

Linear map and covariance: every channel but the accelerometers is linear in the state,
y = C x + D u + bias (D = 0 for every channel here: no sensor sees the torque directly);
the accelerometers are linearised about rest (:meth:`SensorModel.linear_map` at θ2).
The noise covariance R is diagonal: noise² + step²/12 (quantisation counted as uniform
noise of width one step).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import yaml

from flex_msgs_util.names import JOINTS

__all__ = [
    "CHANNEL_UNITS",
    "AccelerometerSet",
    "EncoderSet",
    "SensorConfig",
    "SensorError",
    "SensorModel",
    "StrainGaugeSet",
    "SHIPPED",
    "load_sensors",
    "sensors_from_dict",
    "shipped_sensor_file",
    "tip_normal_accelerations",
]

#: The shipped sensor files (``config/`` of this package), by short name.
SHIPPED = {"quanser": "sensors_quanser_2dsfl.yaml",
           "motor_link_gauges": "sensors_motor_link_gauges.yaml",
           "encoders_only": "sensors_encoders_only.yaml"}


def shipped_sensor_file(name: str) -> Path:
    """The path of a shipped sensor file (:data:`SHIPPED`): the source tree's
    ``src/flex_plant_sim/config/`` or the install's ``share/flex_plant_sim/config/``.

    Raises
    ------
    SensorError
        An unknown name, or the file is nowhere to be found.
    """
    if name not in SHIPPED:
        raise SensorError(f"sensors: expected one of {', '.join(sorted(SHIPPED))}, got "
                          f"{name!r}")
    here = Path(__file__).resolve()
    for root in here.parents:
        for cand in (root / "config" / SHIPPED[name],
                     root / "share" / "flex_plant_sim" / "config" / SHIPPED[name]):
            if cand.is_file():
                return cand
    raise SensorError(f"sensors: the shipped file {SHIPPED[name]} is not installed")

#: Channel kinds of the kernel (:mod:`flex_plant_sim.sensors.kernels`): a linear row of C, or
#: the tip accelerometer of link 1 or link 2.
KIND_LINEAR, KIND_ACCEL1, KIND_ACCEL2 = 0, 1, 2

#: Unit of each channel kind (before a strain gauge's or accelerometer's gain).
CHANNEL_UNITS = {"motor_encoder": "rad", "link_encoder": "rad", "strain": "strain",
                 "tip_accel": "m/s^2"}


class SensorError(ValueError):
    """A sensor file or sensor setting is invalid; the message names the field."""


# ------------------------------------------------------------------------------ the config
@dataclasses.dataclass(frozen=True)
class EncoderSet:
    """Encoders of one kind (motor side on α, or link side on θ), one per joint.

    Attributes
    ----------
    enabled : bool
    counts : tuple of int
        Counts per revolution of the encoder shaft (quadrature counts included), per joint.
    gear : tuple of float
        Revolutions of the encoder shaft per joint-side revolution (the gear ratio when
        the encoder sits on the motor before the gears), per joint.
    noise : tuple of float
        White noise std added to the reading [rad, joint side], per joint.
    """

    enabled: bool = False
    counts: tuple = (4096, 4096)
    gear: tuple = (1.0, 1.0)
    noise: tuple = (0.0, 0.0)

    @property
    def resolution(self) -> np.ndarray:
        """Joint-side step 2π / (counts · gear) [rad], per joint."""
        return 2.0 * np.pi / (np.asarray(self.counts, float) * np.asarray(self.gear, float))


@dataclasses.dataclass(frozen=True)
class StrainGaugeSet:
    """One strain gauge at the root (x = 0) of each link.

    Attributes
    ----------
    enabled : bool
    half_thickness : float
        Distance h from the neutral axis to the gauge [m] (ε = h · curvature).
    gain : tuple of float
        Output per unit strain, per link (1: the output is the strain itself).
    bias : tuple of float
        Constant offset of the output [output units], per link (known: a calibration).
    noise : tuple of float
        White noise std [strain], per link (resolved from ``noise_fraction`` ·
        ``reference_strain`` when the file gives those).
    quantum : tuple of float
        ADC step of the output [output units], 0 for none.
    noise_fraction, reference_strain : tuple of float or None
        What the noise was given as, when it was given as a fraction (kept for reports).
    """

    enabled: bool = False
    half_thickness: float = 0.0
    gain: tuple = (1.0, 1.0)
    bias: tuple = (0.0, 0.0)
    noise: tuple = (0.0, 0.0)
    quantum: tuple = (0.0, 0.0)
    noise_fraction: tuple | None = None
    reference_strain: tuple | None = None


@dataclasses.dataclass(frozen=True)
class AccelerometerSet:
    """One accelerometer at the tip of each link, on the normal of the deformed link.

    Attributes
    ----------
    enabled : bool
    gain : tuple of float
        Output per m/s², per link.
    bias : tuple of float
        Constant offset [output units], per link.
    noise : tuple of float
        White noise std [m/s²], per link.
    quantum : tuple of float
        ADC step of the output [output units], 0 for none.
    """

    enabled: bool = False
    gain: tuple = (1.0, 1.0)
    bias: tuple = (0.0, 0.0)
    noise: tuple = (0.0, 0.0)
    quantum: tuple = (0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """The sensors of an arm (see the module docstring for the laws).

    Attributes
    ----------
    seed : int
        Seed of the noise generator (:meth:`SensorModel.rng`).
    sample_rate : float or None
        Rate at which the sensors are read [Hz] (None: every control period). A consumer
        running at another period refuses the file (:meth:`check_period`).
    motor_encoders, link_encoders : EncoderSet
    strain_gauges : StrainGaugeSet
    tip_accelerometers : AccelerometerSet
    source : str
        Where the configuration came from (for messages).
    """

    seed: int = 0
    sample_rate: float | None = None
    motor_encoders: EncoderSet = EncoderSet()
    link_encoders: EncoderSet = EncoderSet()
    strain_gauges: StrainGaugeSet = StrainGaugeSet()
    tip_accelerometers: AccelerometerSet = AccelerometerSet()
    source: str = "sensors"

    def check_period(self, dt: float) -> None:
        """Refuse a control period ``dt`` [s] the file's ``sample_rate`` does not match.

        Raises
        ------
        SensorError
            If ``sample_rate`` is set and differs from 1/dt by more than 1e-6 relative.
        """
        if self.sample_rate is not None and abs(self.sample_rate * dt - 1.0) > 1e-6:
            raise SensorError(
                f"{self.source}: sample_rate: expected {1.0 / dt:g} Hz (the control period "
                f"{dt:g} s), got {self.sample_rate:g}")


# ------------------------------------------------------------------------------ parsing
_GROUPS = {
    "motor_encoders": ("enabled", "counts", "gear", "noise"),
    "link_encoders": ("enabled", "counts", "gear", "noise"),
    "strain_gauges": ("enabled", "half_thickness", "gain", "bias", "noise", "noise_fraction",
                      "reference_strain", "quantum"),
    "tip_accelerometers": ("enabled", "gain", "bias", "noise", "quantum"),
}
_TOP = ("seed", "sample_rate", *_GROUPS)


def _number(where, value, *, lo=-math.inf, lo_incl=True, integer=False, unit="", nonzero=False):
    """A finite number within the bound, else SensorError naming ``where``."""
    kind = "an integer" if integer else "a number"
    rng = ""
    if lo > -math.inf:
        rng = f" {'>=' if lo_incl else '>'} {lo:g}"
    if nonzero:
        rng = " != 0"
    unit_txt = f" [{unit}]" if unit else ""
    if isinstance(value, str):
        try:  # YAML 1.1 (PyYAML) reads 1e-6 as a string: take the number
            value = float(value)
        except ValueError:
            pass
    bad = (isinstance(value, bool) or not isinstance(value, (int, float))
           or not math.isfinite(value)
           or (integer and not float(value).is_integer())
           or value < lo or (value == lo and not lo_incl) or (nonzero and value == 0))
    if bad:
        raise SensorError(f"{where}: expected {kind}{rng}{unit_txt}, got {value!r}")
    return int(value) if integer else float(value)


def _pair(where, value, **kw):
    """Two numbers (one per joint or link) from a scalar or a list of two."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise SensorError(f"{where}: expected one value or a list of 2 (one per "
                              f"{'link' if 'strain' in where or 'accel' in where else 'joint'}"
                              f"), got {len(value)} values")
        return tuple(_number(f"{where}[{i}]", v, **kw) for i, v in enumerate(value))
    v = _number(where, value, **kw)
    return (v, v)


def _bool(where, value):
    if not isinstance(value, bool):
        raise SensorError(f"{where}: expected true or false, got {value!r}")
    return value


def _group(source, name, data):
    where = f"{source}: {name}"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SensorError(f"{where}: expected a mapping of fields "
                          f"({', '.join(_GROUPS[name])}), got {type(data).__name__}")
    for key in data:
        if key not in _GROUPS[name]:
            raise SensorError(f"{where}: unknown field '{key}' (expected one of: "
                              f"{', '.join(_GROUPS[name])})")
    enabled = _bool(f"{where}.enabled", data.get("enabled", True))
    f = {"enabled": enabled}

    def get(key, default, **kw):
        return _pair(f"{where}.{key}", data.get(key, default), **kw)

    if name.endswith("encoders"):
        f["counts"] = get("counts", 4096, lo=1, integer=True, unit="counts/rev")
        f["gear"] = get("gear", 1.0, lo=0.0, lo_incl=False)
        f["noise"] = get("noise", 0.0, lo=0.0, unit="rad")
        return EncoderSet(**f)
    f["gain"] = get("gain", 1.0, nonzero=True)
    f["bias"] = get("bias", 0.0)
    f["quantum"] = get("quantum", 0.0, lo=0.0, unit="output units")
    if name == "tip_accelerometers":
        f["noise"] = get("noise", 0.0, lo=0.0, unit="m/s^2")
        out = AccelerometerSet(**f)
        unit = "m/s^2"
    else:
        if "half_thickness" not in data and enabled:
            raise SensorError(f"{where}.half_thickness: expected a number > 0 [m] (the "
                              "gauge's distance from the neutral axis), got nothing")
        f["half_thickness"] = _number(f"{where}.half_thickness",
                                      data.get("half_thickness", 1.0), lo=0.0,
                                      lo_incl=False, unit="m")
        has_fraction = "noise_fraction" in data or "reference_strain" in data
        if "noise" in data and has_fraction:
            raise SensorError(f"{where}.noise: expected either noise [strain] or "
                              "noise_fraction with reference_strain, got both")
        if has_fraction:
            for key in ("noise_fraction", "reference_strain"):
                if key not in data:
                    raise SensorError(f"{where}.{key}: expected a number > 0 (noise_fraction "
                                      "and reference_strain go together), got nothing")
            frac = get("noise_fraction", None, lo=0.0)
            ref = get("reference_strain", None, lo=0.0, lo_incl=False, unit="strain")
            f["noise_fraction"], f["reference_strain"] = frac, ref
            f["noise"] = (frac[0] * ref[0], frac[1] * ref[1])
        else:
            f["noise"] = get("noise", 0.0, lo=0.0, unit="strain")
        out = StrainGaugeSet(**f)
        unit = "strain"
    if enabled:
        for i in range(2):
            if out.noise[i] == 0.0 and out.quantum[i] == 0.0:
                raise SensorError(
                    f"{where}.noise[{i}]: expected > 0 [{unit}] or a quantum > 0 (every "
                    "channel needs quantisation and/or white noise), got 0")
    return out


def sensors_from_dict(data, source: str = "sensors") -> SensorConfig:
    """Build a :class:`SensorConfig` from a mapping (the sensor file's content).

    Raises
    ------
    SensorError
        On an unknown key or an invalid value (the message names the field and what it
        expects), or when no channel is enabled.
    """
    if not isinstance(data, dict):
        raise SensorError(f"{source}: expected a mapping of sensor groups "
                          f"({', '.join(_TOP)}), got {type(data).__name__}")
    for key in data:
        if key not in _TOP:
            raise SensorError(f"{source}: unknown field '{key}' (expected one of: "
                              f"{', '.join(_TOP)})")
    seed = _number(f"{source}: seed", data.get("seed", 0), lo=0, integer=True)
    rate = data.get("sample_rate")
    if rate is not None:
        rate = _number(f"{source}: sample_rate", rate, lo=0.0, lo_incl=False, unit="Hz")
    groups = {}
    for name in _GROUPS:
        groups[name] = _group(source, name, data[name]) if name in data else (
            StrainGaugeSet() if name == "strain_gauges" else
            AccelerometerSet() if name == "tip_accelerometers" else EncoderSet())
    if not any(g.enabled for g in groups.values()):
        raise SensorError(f"{source}: expected at least one enabled sensor group "
                          f"({', '.join(_GROUPS)}), got none")
    return SensorConfig(seed=seed, sample_rate=rate, source=source, **groups)


def load_sensors(path: str | Path) -> SensorConfig:
    """Load a sensor file (YAML; the mapping itself or under a top-level ``sensors:``).

    Raises
    ------
    SensorError
        On a missing or unreadable file, invalid YAML, an unknown key or an invalid value.
    """
    path = Path(path)
    src = f"sensor file '{path}'"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SensorError(f"{src}: no such file") from None
    except UnicodeDecodeError:
        raise SensorError(f"{src}: not a text (UTF-8 YAML) file") from None
    except IsADirectoryError:
        raise SensorError(f"{src}: is a folder, expected a YAML file") from None
    except OSError as exc:
        raise SensorError(f"{src}: cannot read ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SensorError(f"{src}: invalid YAML ({exc})") from None
    if isinstance(data, dict) and set(data) == {"sensors"}:
        data = data["sensors"]
    if data is None:
        raise SensorError(f"{src}: expected a mapping of sensor groups, got an empty file")
    return sensors_from_dict(data, source=src)


# ------------------------------------------------------------------------------ the model
def tip_normal_accelerations(model, x, xdot) -> np.ndarray:
    """Inertial acceleration of each link's tip along the deformed link's normal [m/s²].

    Link 1's tip r = (l, v1(l)) in the frame of θ1 (angular rate ω = θ̇1) accelerates as
    (−ω² l − 2ω v̇ − ω̇ v, v̈ − ω² v + ω̇ l) in that frame; link 2's tip adds the same terms
    in the frame of β2 = θ1 + θ2 + φ1'(l)·q1, with link 1's tip acceleration rotated by
    −(θ2 + φ1'(l)·q1). Each is projected on the normal of the deformed tip, rotated from
    the frame's normal by φ_i'(l)·q_i.

    Parameters
    ----------
    model : ArmModel
    x : ndarray (nx,)
        State.
    xdot : ndarray (nx,)
        Its derivative (:meth:`ArmModel.accel`): θ̈ and q̈ are read from it.

    Returns
    -------
    ndarray (2,)
    """
    s, m, l = model.slices, model.m, model.params.length
    L1, L2 = model.link1, model.link2
    th, q = x[s["theta"]], x[s["q"]]
    thd, qd = x[s["theta_dot"]], x[s["q_dot"]]
    thdd, qdd = xdot[s["theta_dot"]], xdot[s["q_dot"]]
    q1, q2, qd1, qd2, qdd1, qdd2 = q[:m], q[m:], qd[:m], qd[m:], qdd[:m], qdd[m:]

    def frame_accel(w, wd, v, vd, vdd):
        return np.array([-w * w * l - 2.0 * w * vd - wd * v, vdd - w * w * v + wd * l])

    def normal(a, psi):
        return -math.sin(psi) * a[0] + math.cos(psi) * a[1]

    a1 = frame_accel(thd[0], thdd[0], L1.phi_l @ q1, L1.phi_l @ qd1, L1.phi_l @ qdd1)
    gam = th[1] + L1.dphi_l @ q1
    c, sn = math.cos(gam), math.sin(gam)
    a1_in_2 = np.array([c * a1[0] + sn * a1[1], -sn * a1[0] + c * a1[1]])
    w2 = thd[0] + thd[1] + L1.dphi_l @ qd1
    wd2 = thdd[0] + thdd[1] + L1.dphi_l @ qdd1
    a2 = a1_in_2 + frame_accel(w2, wd2, L2.phi_l @ q2, L2.phi_l @ qd2, L2.phi_l @ qdd2)
    return np.array([normal(a1, L1.dphi_l @ q1), normal(a2, L2.dphi_l @ q2)])


class SensorModel:
    """The sensors of ``config`` on the arm ``model``.

    Parameters
    ----------
    model : ArmModel
        The arm the sensors sit on (its mode shapes give the strain and the tip motion).
    config : SensorConfig
    compiled : bool or None
        :meth:`measure` runs the numba kernel (:mod:`flex_plant_sim.sensors.kernels`, the
        code the compiled control chain runs) when True, or when None and numba works;
        :meth:`from_noise` (numpy) stays the reference.

    Attributes
    ----------
    names : list of str
        Channel names, in the order of y (module docstring).
    units : list of str
        Unit of each channel's output.
    ny : int
        Number of channels.
    noise_std, step, bias : ndarray (ny,)
        White noise std, quantisation step (0: none) and bias of each channel [output
        units].
    R : ndarray (ny, ny)
        Noise covariance, diag(noise_std² + step²/12).
    has_accel : bool
        True when a channel needs the state derivative (tip accelerometers).
    kind, scale : ndarray (ny,)
        Kernel data: channel kind (0 linear, 1/2 the tip accelerometer of link 1/2) and an
        accelerometer's gain.
    """

    def __init__(self, model, config: SensorConfig, compiled: bool | None = None):
        self.model, self.config = model, config
        s = model.slices
        nx = model.nx
        names, units, rows, noise, step, bias, kind, scale = [], [], [], [], [], [], [], []

        def add(name, unit, row, n, q, b, k=KIND_LINEAR, g=1.0):
            names.append(name)
            units.append(unit)
            rows.append(row)
            noise.append(n)
            step.append(q)
            bias.append(b)
            kind.append(k)
            scale.append(g)

        for group, key, what in ((config.motor_encoders, "alpha", "motor_encoder"),
                                 (config.link_encoders, "theta", "link_encoder")):
            if not group.enabled:
                continue
            res = group.resolution
            for i, joint in enumerate(JOINTS):
                row = np.zeros(nx)
                row[s[key].start + i] = 1.0
                add(f"{joint}_{what}", "rad", row, group.noise[i], res[i], 0.0)
        sg = config.strain_gauges
        if sg.enabled:
            q0, m = s["q"].start, model.m
            for i, link in enumerate((model.link1, model.link2)):
                row = np.zeros(nx)
                row[q0 + i * m: q0 + (i + 1) * m] = sg.gain[i] * sg.half_thickness * link.ddphi_0
                unit = "strain" if sg.gain[i] == 1.0 else f"{sg.gain[i]:g} x strain"
                add(f"link{i + 1}_strain", unit, row, abs(sg.gain[i]) * sg.noise[i],
                    sg.quantum[i], sg.bias[i])
        ac = config.tip_accelerometers
        if ac.enabled:
            for i in range(2):
                unit = "m/s^2" if ac.gain[i] == 1.0 else f"{ac.gain[i]:g} x m/s^2"
                add(f"link{i + 1}_tip_accel", unit, np.zeros(nx), abs(ac.gain[i]) * ac.noise[i],
                    ac.quantum[i], ac.bias[i], KIND_ACCEL1 + i, ac.gain[i])
        self.names, self.units = names, units
        self.ny = len(names)
        self._C_lin = np.array(rows).reshape(self.ny, nx)
        self.noise_std = np.array(noise, float)
        self.step = np.array(step, float)
        self.bias = np.array(bias, float)
        self.kind = np.array(kind, np.int64)
        self.scale = np.array(scale, float)
        self.has_accel = bool(np.any(self.kind != KIND_LINEAR))
        self.R = np.diag(self.noise_std**2 + self.step**2 / 12.0)
        self.D = np.zeros((self.ny, 2))
        self._kernel = self._arm = None
        if compiled is None or compiled:
            try:
                from .kernels import AVAILABLE, measure_into

                if not AVAILABLE:
                    raise ImportError("numba is not installed")
                if self.has_accel:
                    from ..compiled import CompiledArm

                    self._arm = CompiledArm(model)
                self._kernel, self._arrays = measure_into, self.kernel_arrays()
            except ImportError:
                if compiled:
                    raise

    # -------------------------------------------------------------------------- maps
    def rng(self) -> np.random.Generator:
        """A fresh noise generator seeded by the file's seed."""
        return np.random.default_rng(self.config.seed)

    def linear_map(self, theta2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """C (ny, nx) and D (ny, 2) of y ≈ C x + D u + bias about rest at θ = [0, θ2].

        Encoders and strain gauges are exactly linear (their rows do not depend on θ2);
        a tip accelerometer is linearised about rest (rates zero, so the centripetal and
        Coriolis terms drop): a_n1 ≈ l θ̈1 + φ1(l)·q̈1, a_n2 ≈ cos θ2 (l θ̈1 + φ1(l)·q̈1)
        + l (θ̈1 + θ̈2 + φ1'(l)·q̈1) + φ2(l)·q̈2, with [θ̈; q̈] the rows of the linear model
        M₀⁻¹(−K x − D ẋ) (:func:`flex_plant_sim.linear.linearise_at_rest`).
        """
        C = self._C_lin.copy()
        if self.has_accel:
            C[self.kind != KIND_LINEAR] = self._accel_rows(float(theta2))
        return C, self.D.copy()

    def _accel_rows(self, theta2):
        from ..linear import linearise_at_rest

        model = self.model
        nq, m, l = model.nq, model.m, model.params.length
        M, K = linearise_at_rest(model, theta2)
        Dm = np.zeros_like(M)
        Dm[2:nq, 2:nq] = model.D
        Minv = np.linalg.inv(M)
        # [Q̈; α̈] = −M⁻¹ K ξ − M⁻¹ D ξ̇ (+ M⁻¹ B u: only α̈, which no accelerometer reads)
        acc = np.hstack([-Minv @ K, -Minv @ Dm])[:nq]  # rows of θ̈1, θ̈2, q̈ on [ξ; ξ̇]
        L1, L2 = model.link1, model.link2
        a1 = l * acc[0] + L1.phi_l @ acc[2: 2 + m]
        a2 = (math.cos(theta2) * a1 + l * (acc[0] + acc[1] + L1.dphi_l @ acc[2: 2 + m])
              + L2.phi_l @ acc[2 + m:])
        rows = []
        for i, k in enumerate(self.kind):
            if k != KIND_LINEAR:
                rows.append(self.scale[i] * (a1 if k == KIND_ACCEL1 else a2))
        return np.array(rows)

    def ideal(self, x, u, xdot=None) -> np.ndarray:
        """The noise-free reading before quantisation: s + bias (module docstring).

        Parameters
        ----------
        x : ndarray (nx,)
            Plant state.
        u : ndarray (2,)
            Motor torque held at the sample [N m] (no channel reads it: D = 0).
        xdot : ndarray (nx,), optional
            State derivative; needed only with tip accelerometers (computed with
            :meth:`ArmModel.accel` when not given).
        """
        x = np.asarray(x, float)
        y = self._C_lin @ x + self.D @ np.asarray(u, float) + self.bias
        if self.has_accel:
            if xdot is None:
                xdot = self.model.accel(x, np.asarray(u, float))
            a = tip_normal_accelerations(self.model, x, np.asarray(xdot, float))
            for i, k in enumerate(self.kind):
                if k != KIND_LINEAR:
                    y[i] = self.scale[i] * a[k - KIND_ACCEL1] + self.bias[i]
        return y

    def from_noise(self, x, u, w, xdot=None) -> np.ndarray:
        """The reading with the standard normal draws ``w`` (ny,): Q(ideal + noise_std w).

        Quantisation rounds half up, ``step · floor(v / step + 1/2)``, the same in the
        kernel (:func:`flex_plant_sim.sensor_kernels.measure_into`).
        """
        y = self.ideal(x, u, xdot) + self.noise_std * np.asarray(w, float)
        q = self.step > 0.0
        y[q] = self.step[q] * np.floor(y[q] / self.step[q] + 0.5)
        return y

    def measure(self, x, u, rng: np.random.Generator, xdot=None) -> np.ndarray:
        """One sample of the sensors at the state ``x`` (draws ``ny`` normals from ``rng``:
        a block ``rng.standard_normal((n, ny))`` drawn at once gives the same numbers row by
        row, which is how a compiled loop can take the noise of a whole run).

        Returns
        -------
        ndarray (ny,)
            The readings, in the order of :attr:`names` [output units].
        """
        w = rng.standard_normal(self.ny)
        if self._kernel is None:
            return self.from_noise(x, u, w, xdot)
        x = np.ascontiguousarray(x, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if xdot is None:
            xdot = self._arm.accel(x, u) if self.has_accel else x  # (read only with accels)
        y = np.empty(self.ny)
        self._kernel(*self._arrays, x, np.ascontiguousarray(xdot, dtype=np.float64), u, w, y)
        return y

    def kernel_arrays(self) -> tuple:
        """The arrays of :func:`flex_plant_sim.sensor_kernels.measure_into`, in order:
        (kind, C, D, scale, bias, noise_std, step, tip)."""
        model = self.model
        tip = np.concatenate([[model.params.length, model.m], model.link1.phi_l,
                              model.link1.dphi_l, model.link2.phi_l, model.link2.dphi_l])
        return tuple(np.ascontiguousarray(a) for a in (
            self.kind, self._C_lin, self.D, self.scale, self.bias, self.noise_std, self.step,
            tip.astype(float)))
