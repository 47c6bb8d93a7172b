"""State estimator of the flexible arm (ROS-free): the full state from what sensors give.

The controllers read x = [θ (2), q (2m), α (2), θ̇ (2), q̇ (2m), α̇ (2)]
(:func:`flex_plant_sim.types.state_slices`); a real arm measures encoders, base strain
gauges and perhaps tip accelerometers (:mod:`flex_plant_sim.sensors`). This module
estimates x from the sensor vector y and the torque u.

The estimator: a Kalman filter on the arm linearised at rest, scheduled on θ2, with
disturbance states
------------------------------------------------------------------------------------
- Model: M₀(θ2) ξ̈ + D ξ̇ + K ξ = B (u + d_τ) + E d_f, ξ = [θ, q, α]
  (:func:`flex_plant_sim.linear.linearise_at_rest`; D the modal damping and the rotors'
  viscous friction, B the motor torques on α), discretised exactly at the control period
  with the torque held (zero-order hold, ``scipy.linalg.expm``).
- Disturbance states z = [x; d]: d_τ (2), a torque on each rotor, and d_f, a generalised
  force (a "load") on the first mode of each link whose quasi-static deflection the
  sensors see (:func:`check_observability`). Both are random walks. They carry what the
  nominal linear model gets wrong: rotor friction, the Coriolis and centrifugal terms the
  linearisation drops, a payload or stiffness that is not the nominal one.
- Noise: R from the sensor file (:attr:`flex_plant_sim.sensors.SensorModel.R`); process
  noise Q from :class:`ProcessNoise` (white torque and modal force, and the disturbances'
  random-walk intensities; a documented choice, settable).
- Gains: the steady-state Kalman gain of each design point (``scipy.linalg.
  solve_discrete_are``), on a grid of θ2 over [0, π] (the linear model depends on θ2
  through cos θ2 only, so |θ2| wrapped to [0, π] is the scheduling variable, as in
  :class:`flex_fast_hinf.design.GainSchedule`); the model matrices and the gains are
  interpolated linearly in θ2 between grid points.
- Step (:meth:`StateEstimator.step`, the numba kernel :func:`flex_estimator.kernels.
  estimator_step` does the same): with w the interpolation weight at the previous
  estimate's θ2,
  z⁻ = A(θ2) z + B(θ2) u,  r = y − C(θ2) x⁻ − D u − bias,  z = z⁻ + K(θ2) r.
- Measured intervals (a driver's jitter, lost samples): ``step(y, u, dt=h)`` predicts
  over the interval h instead of the control period. Inside :attr:`StateEstimator.dt_band`
  (default [0.5, 2] control periods, the band of the stack's interval counters) A and B
  come from a table of exact discretisations over the band (every 0.05 period),
  interpolated linearly in h and θ2 (:func:`flex_estimator.kernels.estimator_step_dt`);
  a longer gap is predicted in equal steps inside the band
  (:meth:`StateEstimator.interval_steps`), the sample's torque held. The correction uses
  the gain of the gap rounded to whole periods (:attr:`StateEstimator.K_gap`, up to
  ``max_gap``: the steady-state gain of the arm sampled at that gap; the one-period gain
  within half a period of the period). Every error map is checked stable. Measured
  (SNHC on estimates offline, the Quanser-like file): under ±30 % uniform period jitter
  the one-period prediction makes the link-rate estimate error grow from 0.2 % to 9 % of
  its RMS and q21's from 1.4 % to 3.1 %, the measured interval keeps them at the
  no-jitter values; a filter that gets every 6th sample diverges with the one-period gain
  and is as good as with every sample with the gap's (docs/SENSORS.md). An interval of
  exactly the control period runs the one-period step (bit for bit what ``step(y, u)``
  does).
- Start (:meth:`StateEstimator.initial_state`): at rest at the posture the encoders read
  (α from the motor encoders, θ from the link encoders or, without them, θ = α), q and
  every rate 0; the first sample only corrects.

Why this design (measured on recorded SNHC runs of the nominal plant and of perturbed
plants of the study's Monte Carlo (draws 0 and 1 and a corner of its ranges), the
Quanser-like sensor file): prediction with the full nonlinear model (the plant's RK4
step) and the same at-rest gains is exact on the nominal plant, but without disturbance
states it ignores the strain gauges (its model is trusted far above them) and on the
perturbed plants its tip deflections are 42-100 % wrong; with them its error dynamics leave
the unit circle at moving, deflected states (the at-rest gain does not fit the moving
Jacobian) and it diverges within 3-5 s. A full EKF (covariance propagated with the Jacobian
at the estimate) costs at least 17 plant steps (~200 µs) per step and was 6-51 % wrong on
the perturbed tip deflections. This filter is stable by construction at every frozen θ2,
keeps the tip deflections within 2-4 % on the perturbed plants (3 % on the first modal
coordinates of the nominal one) and costs 0.7 µs per step in compiled code.

Observability (:func:`check_observability`): what the controllers need of the links is
their first mode, both its vibration and its quasi-static deflection (the fast controller
subtracts the quasi-static manifold). A rank test passes encoders only (the link modes
couple into the hub and rotor angles through the mass matrix), so the check is
quantitative and noise-weighted: a link deflection of a stated amplitude must show in
R^-1/2 y by at least ``threshold`` standard deviations per sample, (a) for every flexible
mode of the arm (a PBH test per mode, the mode shape scaled to the stated amplitude of the
first-mode coordinate it moves most) and (b) for a quasi-static deflection of each link
(a steady load: no acceleration, no rotation of the hubs; only a sensor of bending sees
it). Encoders only fail (b) exactly: a steady load bends a link without moving any
encoder.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import eigh, expm, solve_discrete_are

from flex_plant_sim.linear import linearise_at_rest
from flex_plant_sim.sensors import KIND_LINEAR, SensorConfig, SensorModel

__all__ = [
    "DEFAULT_AMPLITUDE",
    "DEFAULT_THRESHOLD",
    "EstimatorError",
    "Observability",
    "ProcessNoise",
    "StateEstimator",
    "UnobservableError",
    "check_observability",
    "estimator_model",
]

#: Stated link deflection amplitude of the observability check: tip deflection v_i(l) [m]
#: per link, 10 % of its RMS over the paper scenario (SNHC, ``residual`` gains, the true
#: state, 6 s: RMS v1(l) = 7.70 mm, v2(l) = 2.77 mm; ``closed_loop.run_offline(
#: build_stack('snhc', 'residual'), 6.0)``): the estimate error target is 10 % of the
#: modal coordinates' RMS, so a deflection of that size must stand out of the noise.
DEFAULT_AMPLITUDE = (0.77e-3, 0.277e-3)

#: Standard deviations per sample (R^-1/2-weighted norm of the sensor signal) a deflection
#: of the stated amplitude must reach (our choice: one; the shipped gauge files reach 4-5
#: for the quasi-static deflection, encoders only reach 0).
DEFAULT_THRESHOLD = 1.0


class EstimatorError(ValueError):
    """An estimator setting is invalid, or no admissible gain exists; names the field."""


class UnobservableError(EstimatorError):
    """The sensors cannot see what the controllers need (one line: what and why)."""


@dataclasses.dataclass(frozen=True)
class ProcessNoise:
    """Process noise of the estimator's model (the documented default is our choice).

    Attributes
    ----------
    torque : float
        Std of a white torque disturbance on each rotor, constant over a period [N m]
        (default 1e-3: 0.5 % of the paper scenario's peak torque).
    modal : float
        Std of a white generalised force on each modal coordinate, constant over a period
        [N m per unit q] (default 1e-4).
    torque_drift : float
        Random-walk intensity of the rotor torque disturbances d_τ [N m/√s] (default 0.1:
        a friction of 0.01 N m is found in ~10 ms).
    load_drift : float
        Random-walk intensity of the link loads d_f [N m per unit q /√s] (default 0.01).

    The defaults were chosen by a scan of the closed loop (SNHC on estimates, the
    nominal plant and perturbed plants of the study's Monte Carlo): larger white terms
    put encoder and gauge noise into the rates; smaller drifts leave the gauges unused
    on a plant that is not the nominal one.
    """

    torque: float = 1e-3
    modal: float = 1e-4
    torque_drift: float = 0.1
    load_drift: float = 0.01

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v >= 0.0):
                raise EstimatorError(f"process noise '{f.name}': expected a finite number "
                                     f">= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))


# ------------------------------------------------------------------------------ the model
def _continuous(model, theta2):
    """Continuous model ẋ = A x + B u + G f at rest at θ = [0, θ2]: A (nx, nx), B (nx, 2),
    G (nx, n) (generalised forces on the modal coordinates)."""
    nq, n = model.nq, model.n
    M, K = linearise_at_rest(model, theta2)
    N = nq + 2
    Dm = np.zeros((N, N))
    Dm[2:nq, 2:nq] = model.D
    Dm[nq:, nq:] = model.params.rotor_viscous * np.eye(2)
    Minv = np.linalg.inv(M)
    A = np.zeros((2 * N, 2 * N))
    A[:N, N:] = np.eye(N)
    A[N:, :N] = -Minv @ K
    A[N:, N:] = -Minv @ Dm
    B = np.zeros((2 * N, 2))
    B[N:] = Minv[:, nq:]
    G = np.zeros((2 * N, n))
    G[N:] = Minv[:, 2:nq]
    return A, B, G


def estimator_model(model, theta2: float, dt: float, loads=(0, 1)):
    """The estimator's discrete model at rest at θ = [0, θ2], period ``dt`` [s].

    Parameters
    ----------
    model : ArmModel
    theta2 : float
        Design posture [rad].
    dt : float
        Control period [s] (zero-order hold).
    loads : sequence of int
        Links (0, 1) whose first-mode load d_f is a state.

    Returns
    -------
    A : ndarray (nz, nz)
        z = [x (nx), d_τ (2), d_f (len(loads))] → z at the next sample.
    B : ndarray (nz, 2)
        Torque input (held over the period) [per N m].
    W : ndarray (nz, 2 + n + 2 + len(loads))
        How the process noises enter: white torque (2), white modal force (n), then the
        random-walk increments of d_τ and d_f.
    """
    nx, n, m = model.nx, model.n, model.m
    Ac, Bc, Gc = _continuous(model, theta2)
    cols = [m * i for i in loads]
    nd = 2 + len(cols)
    nw = 2 + n
    # exact ZOH of [ẋ; 0] = [A x + B u + B d_τ + G w_f + G_f d_f] with every input held
    F = np.hstack([Bc, Gc])
    Z = np.zeros((nx + nw, nx + nw))
    Z[:nx, :nx] = Ac * dt
    Z[:nx, nx:] = F * dt
    E = expm(Z)
    Ad, Fd = E[:nx, :nx], E[:nx, nx:]
    Bd, Gd = Fd[:, :2], Fd[:, 2:]
    nz = nx + nd
    A = np.eye(nz)
    A[:nx, :nx] = Ad
    A[:nx, nx:nx + 2] = Bd
    A[:nx, nx + 2:] = Gd[:, cols]
    B = np.zeros((nz, 2))
    B[:nx] = Bd
    W = np.zeros((nz, nw + nd))
    W[:nx, :2] = Bd
    W[:nx, 2:nw] = Gd
    W[nx:, nw:] = np.eye(nd)
    return A, B, W


# ------------------------------------------------------------------------------ observability
@dataclasses.dataclass(frozen=True)
class Observability:
    """What the sensors see of the links (:func:`check_observability`).

    Attributes
    ----------
    static : tuple of float
        Per link: noise-weighted signal (standard deviations per sample) of a quasi-static
        deflection of the stated amplitude.
    modes : tuple of (float, float)
        Per flexible mode of the arm at rest (θ2 = 0): (ω [rad/s], noise-weighted signal
        of the mode at the stated amplitude).
    threshold : float
    lost : tuple of str
        One phrase per thing below the threshold ('' items never).
    loads : tuple of int
        Links whose load state the estimator can carry (quasi-static deflection seen).
    """

    static: tuple
    modes: tuple
    threshold: float
    lost: tuple
    loads: tuple

    @property
    def ok(self) -> bool:
        """True when every check reaches the threshold."""
        return not self.lost

    def message(self) -> str:
        """One line: what cannot be seen and why ('' when everything is seen)."""
        if self.ok:
            return ""
        return ("the sensors cannot see what the controllers need: " + "; ".join(self.lost)
                + " (add strain gauges, or allow_unobservable to run on the model alone)")


def _amplitudes(model, amplitude):
    if amplitude is None:
        amplitude = DEFAULT_AMPLITUDE
    amp = np.broadcast_to(np.asarray(amplitude, float), (2,))
    if not np.all(np.isfinite(amp) & (amp > 0)):
        raise EstimatorError(f"amplitude: expected 2 tip deflections > 0 [m], got {amplitude!r}")
    # first-mode coordinate per link giving that tip deflection
    return amp, amp / np.abs([model.link1.phi_l[0], model.link2.phi_l[0]])


def check_observability(model, sensors: SensorModel, *, amplitude=None,
                        threshold: float = DEFAULT_THRESHOLD,
                        allow_unobservable: bool = False) -> Observability:
    """Can the sensors see the first mode of each link, above their noise?

    Criterion (module docstring): a link deflection whose tip deflection is ``amplitude``
    must raise ‖R^-1/2 Δy‖ to at least ``threshold`` per sample, (a) for every flexible
    mode of the arm linearised at rest (θ2 = 0; Δy the amplitude of the mode's sensor
    signal, positions and rates, the mode shape scaled so that the first-mode coordinate
    it moves most, relative to that coordinate's stated amplitude, is at that amplitude)
    and (b) for a quasi-static deflection of each link (held by a steady load: the hubs
    and rotors do not move and nothing accelerates, so only the channels that read
    positions count, and of those only the ones that read bending).

    Parameters
    ----------
    model : ArmModel
        The estimator's model.
    sensors : SensorModel
        The sensors (on ``model``).
    amplitude : sequence of 2 float, optional
        Tip deflection per link [m] (default :data:`DEFAULT_AMPLITUDE`).
    threshold : float
        Standard deviations per sample (default :data:`DEFAULT_THRESHOLD`).
    allow_unobservable : bool
        Return the result with what is lost instead of raising.

    Raises
    ------
    UnobservableError
        If something is below the threshold and ``allow_unobservable`` is False; the
        message is one line naming what cannot be seen and why.
    """
    if not (math.isfinite(threshold) and threshold > 0):
        raise EstimatorError(f"threshold: expected a number > 0, got {threshold!r}")
    amp_m, amp_q = _amplitudes(model, amplitude)
    m, nq = model.m, model.nq
    Rih = 1.0 / np.sqrt(np.diag(sensors.R))
    lost = []
    # (b) quasi-static deflection of each link: q_i1 at its amplitude, nothing else moves
    C0 = np.where((sensors.kind == KIND_LINEAR)[:, None], sensors.linear_map(0.0)[0], 0.0)
    q0 = model.slices["q"].start
    static = []
    for i in range(2):
        s = float(np.linalg.norm(Rih * C0[:, q0 + i * m]) * amp_q[i])
        static.append(s)
        if s < threshold:
            why = ("a steady load bends it without moving any channel"
                   if s == 0.0 else f"its signal is {s:.2g} σ")
            lost.append(f"link {i + 1}'s quasi-static deflection ({why}; needed >= "
                        f"{threshold:g} σ at a {amp_m[i] * 1e3:.3g} mm tip deflection)")
    # (a) every flexible mode at rest: real mode shapes of the pencil (K, M)
    M, K = linearise_at_rest(model, 0.0)
    lam, Phi = eigh(K, M)
    C, _ = sensors.linear_map(0.0)
    modes = []
    scale = max(abs(lam).max(), 1.0)
    for k in range(len(lam)):
        if lam[k] < 1e-9 * scale:  # rigid motion: carries no deflection
            continue
        w = math.sqrt(lam[k])
        phi = Phi[:, k]
        rel = np.abs(phi[2 + np.arange(2) * m]) / amp_q  # q_11, q_21 against their amplitude
        if rel.max() < 1e-12 * np.abs(phi).max():
            continue
        phi = phi / rel.max()
        y = C[:, :nq + 2] @ phi + 1j * w * (C[:, nq + 2:] @ phi)  # ẋ of the mode: iω φ
        s = float(np.linalg.norm(Rih * np.abs(y)))
        modes.append((w, s))
        if s < threshold:
            lost.append(f"the mode at {w:.3g} rad/s (its signal is {s:.2g} σ; needed >= "
                        f"{threshold:g} σ)")
    loads = tuple(i for i in range(2) if static[i] >= threshold)
    result = Observability(static=tuple(static), modes=tuple(modes), threshold=float(threshold),
                           lost=tuple(lost), loads=loads)
    if lost and not allow_unobservable:
        raise UnobservableError(f"{sensors.config.source}: {result.message()}")
    return result


# ------------------------------------------------------------------------------ the estimator
class StateEstimator:
    """Scheduled Kalman filter of the arm state with disturbance states (module docstring).

    Parameters
    ----------
    model : ArmModel
        The estimator's model (the controllers' design model; same modes as the plant).
    sensors : SensorConfig
        The sensor file's content (its channels, noise and seed).
    dt : float
        Control period [s].
    noise : ProcessNoise, optional
    n_grid : int
        Design points of the θ2 schedule over [0, π] (>= 2).
    allow_unobservable : bool
        Run even when :func:`check_observability` finds what the sensors cannot see
        (the result, with the loss, is :attr:`observability`); the link loads the sensors
        cannot see are left out of the model.
    amplitude, threshold
        Passed to :func:`check_observability`.
    compiled : bool or None
        Step with the numba kernel (None: when numba is available; True: fail without).
    dt_band : (float, float)
        Intervals a step may predict over, in control periods (``step(..., dt=h)``; h is
        clamped to it).
    max_gap : int
        Longest gap between samples [periods] with a gain of its own (:attr:`K_gap`; a
        longer gap uses the longest's). Each period above 1 costs a Riccati solution per
        design point at construction (about 0.1 s on 2 cores); 1: the one-period gain for
        every gap (no samples are lost in lockstep).

    Attributes
    ----------
    sensors : SensorModel
        The sensors on ``model``.
    observability : Observability
    grid : ndarray (g,)
        Schedule points θ2 [rad].
    A, B, K, C : ndarray (g, ...)
        The schedule: model (nz, nz), torque input (nz, 2), gain (nz, ny), measurement map
        (ny, nx) at each grid point.
    z : ndarray (nz,)
        The estimate [x; d_τ; d_f].
    loads : tuple of int
        Links whose first-mode load is a state.
    dts : ndarray (n,)
        Intervals of the discretisation table [s] (over ``dt_band``).
    A_dt, B_dt : ndarray (n, g, nz, nz), (n, g, nz, 2)
        Model and torque input at each interval and grid point (``A_dt[j]`` at ``dts[j]``).
    K_gap : ndarray (max_gap + 1, g, nz, ny)
        Gain of a sample m periods after the previous one (``K_gap[1]`` is ``K``).
    max_gap : int
        The longest gap with a gain of its own (``max_gap`` as asked, or less:
        :attr:`gap_limit` says why).
    """

    #: Spacing of the interval table [control periods].
    DT_STEP = 0.05
    #: Predictions at most over one gap between samples (:meth:`interval_steps`).
    MAX_PREDICTIONS = 50
    #: The largest ``max_gap`` (the paper's arm at 1 ms has no Kalman gain for a gap of 27
    #: periods: a mode aliases).
    MAX_GAP = 25

    def __init__(self, model, sensors: SensorConfig, dt: float, noise: ProcessNoise | None = None,
                 n_grid: int = 13, *, allow_unobservable: bool = False, amplitude=None,
                 threshold: float = DEFAULT_THRESHOLD, compiled: bool | None = None,
                 dt_band=(0.5, 2.0), max_gap: int = 1):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise EstimatorError(f"dt: expected a control period > 0 [s], got {dt!r}")
        if isinstance(n_grid, bool) or not isinstance(n_grid, int) or n_grid < 2:
            raise EstimatorError(f"n_grid: expected an integer >= 2, got {n_grid!r}")
        if not isinstance(sensors, SensorConfig):
            raise EstimatorError(f"sensors: expected a SensorConfig (load_sensors), got "
                                 f"{type(sensors).__name__}")
        sensors.check_period(float(dt))
        self.model, self.dt = model, float(dt)
        self.noise = noise if noise is not None else ProcessNoise()
        self.sensors = SensorModel(model, sensors)
        self.observability = check_observability(
            model, self.sensors, amplitude=amplitude, threshold=threshold,
            allow_unobservable=allow_unobservable)
        self.loads = self.observability.loads
        self.nx = model.nx
        self.nz = model.nx + 2 + len(self.loads)
        self.ny = self.sensors.ny
        self.grid = np.linspace(0.0, math.pi, n_grid)
        A, B, K, C = [], [], [], []
        self._Q = []  # process noise of each design point (the gap gains need it)
        for t in self.grid:
            a, b, k, c = self._design(float(t))
            A.append(a)
            B.append(b)
            K.append(k)
            C.append(c)
        self.A, self.B, self.K, self.C = (np.ascontiguousarray(np.array(v)) for v in (A, B, K, C))
        if isinstance(max_gap, bool) or not isinstance(max_gap, int) or not (
                1 <= max_gap <= self.MAX_GAP):
            raise EstimatorError(f"max_gap: expected an integer in [1, {self.MAX_GAP}] "
                                 f"periods, got {max_gap!r}")
        self._gap_gains(max_gap)
        self.D = np.ascontiguousarray(self.sensors.D)
        self.bias = np.ascontiguousarray(self.sensors.bias)
        self._interval_table(dt_band)
        self._kernel = self._kernel_dt = None
        if compiled is None or compiled:
            try:
                from .kernels import AVAILABLE, estimator_step, estimator_step_dt

                if not AVAILABLE:
                    raise ImportError("numba is not installed")
                self._kernel, self._kernel_dt = estimator_step, estimator_step_dt
            except ImportError:
                if compiled:
                    raise
        self.reset()

    def _interval_table(self, band):
        """A and B over the interval band (module docstring, "Measured intervals")."""
        try:
            lo, hi = (float(v) for v in band)
        except (TypeError, ValueError):
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= 1.0 <= hi <= 10.0):
            raise EstimatorError(f"dt_band: expected (lo, hi) control periods with "
                                 f"0 < lo <= 1 <= hi <= 10, got {band!r}")
        self.dt_band = (lo, hi)
        n = max(2, int(round((hi - lo) / self.DT_STEP)) + 1)
        self.dts = np.linspace(lo, hi, n) * self.dt
        A = np.empty((n, len(self.grid), self.nz, self.nz))
        B = np.empty((n, len(self.grid), self.nz, 2))
        eye = np.eye(self.nz)
        for j, h in enumerate(self.dts):
            for i, t in enumerate(self.grid):
                A[j, i], B[j, i], _ = estimator_model(self.model, float(t), float(h),
                                                      self.loads)
                Ca = np.hstack([self.C[i], np.zeros((self.ny, self.nz - self.nx))])
                rho = float(np.abs(np.linalg.eigvals((eye - self.K[i] @ Ca) @ A[j, i])).max())
                if not rho < 1.0:
                    raise EstimatorError(
                        f"dt_band: the filter is unstable over an interval of {h:.6g} s at "
                        f"θ2 = {t:.3f} rad (spectral radius {rho:.6f}); narrow the band")
        self.A_dt, self.B_dt = np.ascontiguousarray(A), np.ascontiguousarray(B)

    def initial_state(self, y) -> np.ndarray:
        """The state at rest at the posture the encoders of the sample ``y`` read: α from
        the motor encoders, θ from the link encoders (without them θ = α: no joint
        deflection at rest), q and every rate 0 (nx,)."""
        y = np.asarray(y, float)
        if y.shape != (self.ny,) or not np.all(np.isfinite(y)):
            raise EstimatorError(f"y: expected {self.ny} finite readings "
                                 f"({', '.join(self.sensors.names)}), got {y.tolist()!r}")
        names = self.sensors.names
        sl = self.model.slices
        x = np.zeros(self.nx)
        for i, joint in enumerate(("joint1", "joint2")):
            motor, link = f"{joint}_motor_encoder", f"{joint}_link_encoder"
            alpha = y[names.index(motor)] if motor in names else None
            theta = y[names.index(link)] if link in names else alpha
            if theta is None:  # no encoder on this joint: the posture is not read
                continue
            x[sl["theta"].start + i] = theta
            x[sl["alpha"].start + i] = theta if alpha is None else alpha
        return x

    def _design(self, theta2):
        nx, ny = self.nx, self.ny
        A, B, W = estimator_model(self.model, theta2, self.dt, self.loads)
        C, _ = self.sensors.linear_map(theta2)
        Ca = np.hstack([C, np.zeros((ny, self.nz - nx))])
        pn = self.noise
        n = self.model.n
        sd = np.concatenate([np.full(2, pn.torque), np.full(n, pn.modal),
                             np.full(2, pn.torque_drift * math.sqrt(self.dt)),
                             np.full(len(self.loads), pn.load_drift * math.sqrt(self.dt))])
        Q = (W * sd**2) @ W.T
        R = self.sensors.R
        try:
            P = solve_discrete_are(A.T, Ca.T, Q, R)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise EstimatorError(f"no steady-state Kalman gain at θ2 = {theta2:.3f} rad "
                                 f"({exc})") from None
        S = Ca @ P @ Ca.T + R
        K = np.linalg.solve(S, Ca @ P).T  # P Caᵀ S⁻¹ (S, P symmetric)
        # The filter's error map (I − K C) A must be stable: check it (not the solver).
        rho = float(np.abs(np.linalg.eigvals((np.eye(self.nz) - K @ Ca) @ A)).max())
        if not (np.all(np.isfinite(K)) and rho < 1.0):
            raise EstimatorError(f"no stable steady-state Kalman gain at θ2 = {theta2:.3f} "
                                 f"rad (spectral radius {rho:.6f})")
        self._Q.append(Q)
        return A, B, K, C

    def _gap_gains(self, max_gap):
        """K_gap[m]: the steady-state Kalman gain of the arm sampled every m periods
        (m − 1 samples lost: the model A^m, the process noise Σ_k A^k Q A^kᵀ over the gap;
        ``solve_discrete_are``), m = 2 .. ``max_gap``; K_gap[0] = K_gap[1] = K. Checked
        stable: (I − K_m C) A^m (a gap of m repeated for ever). The table ends before the
        first gap without such a gain at every design point (a gap so long that a mode
        aliases; :attr:`max_gap` is then smaller than asked). The one-period gain is no
        substitute: a filter that gets every 6th sample with it diverges."""
        g, nz, nx, ny = len(self.grid), self.nz, self.nx, self.ny
        Kg = np.empty((max_gap + 1, g, nz, ny))
        Kg[0], Kg[1] = self.K, self.K
        eye = np.eye(nz)
        R = self.sensors.R
        top = max_gap
        self.gap_limit = ""  # why the table ends before max_gap ('' when it does not)
        for i in range(g):
            A, Q = self.A[i], self._Q[i]
            Ca = np.hstack([self.C[i], np.zeros((ny, nz - nx))])
            Am, Qm = A.copy(), Q.copy()
            for m in range(2, top + 1):
                Am = A @ Am
                Qm = A @ Qm @ A.T + Q
                Qm = 0.5 * (Qm + Qm.T)  # symmetric to rounding (the solver checks)
                why = ""
                try:
                    P = solve_discrete_are(Am.T, Ca.T, Qm, R)
                    S = Ca @ P @ Ca.T + R
                    K = np.linalg.solve(S, Ca @ P).T
                    rho = float(np.abs(np.linalg.eigvals((eye - K @ Ca) @ Am)).max())
                    if not (np.all(np.isfinite(K)) and rho < 1.0):
                        why = f"spectral radius {rho:.6f}"
                except (ValueError, np.linalg.LinAlgError) as exc:
                    why = " ".join(str(exc).split())
                if why:
                    top = m - 1
                    self.gap_limit = (f"no stable gain for a gap of {m} periods at θ2 = "
                                      f"{self.grid[i]:.3f} rad ({why})")
                    break
                Kg[m, i] = K
        self.max_gap = top
        self.K_gap = np.ascontiguousarray(Kg[:top + 1])

    # -------------------------------------------------------------------------- running
    def reset(self, x0=None) -> None:
        """Start from ``x0`` (nx,) (default: rest at zero), disturbances zero; the next
        :meth:`step` only corrects (no prediction before the first sample)."""
        z = np.zeros(self.nz)
        if x0 is not None:
            x0 = np.asarray(x0, float)
            if x0.shape != (self.nx,) or not np.all(np.isfinite(x0)):
                raise EstimatorError(f"x0: expected {self.nx} finite values, got {x0!r}")
            z[:self.nx] = x0
        self.z = z
        self._first = True

    @property
    def x(self) -> np.ndarray:
        """The state estimate (nx,) (a copy)."""
        return self.z[:self.nx].copy()

    @property
    def disturbances(self) -> np.ndarray:
        """Estimated d_τ [N m] (2) and link loads (one per entry of :attr:`loads`)."""
        return self.z[self.nx:].copy()

    def _weights(self, theta2):
        """(i, w): the grid interval and the weight of point i + 1 at |θ2| wrapped."""
        g = self.grid
        t = abs((float(theta2) + math.pi) % (2.0 * math.pi) - math.pi)
        t = min(max(t, g[0]), g[-1])
        i = min(max(int(np.searchsorted(g, t)) - 1, 0), len(g) - 2)
        return i, (t - g[i]) / (g[i + 1] - g[i])

    def step(self, y, u, dt: float | None = None) -> np.ndarray:
        """Update with the sample ``y`` (ny,) and the torque ``u`` [N m] (2,) held over the
        interval that ended at it; returns the state estimate (a copy).

        ``dt``: that interval [s] (None or exactly the control period: the one-period
        step; else clamped to :attr:`dt_band` and predicted from the interval table).

        Raises
        ------
        EstimatorError
            If ``y`` or ``u`` has the wrong shape or is not finite, or ``dt`` is not a
            finite number > 0 (nothing changes).
        """
        if dt is not None and dt != self.dt:
            if isinstance(dt, bool) or not (isinstance(dt, (int, float))
                                            and math.isfinite(dt) and dt > 0):
                raise EstimatorError(f"dt: expected an interval > 0 [s], got {dt!r}")
            return self._step_interval(y, u, float(dt))
        y = np.asarray(y, float)
        u = np.asarray(u, float)
        if y.shape != (self.ny,) or not np.all(np.isfinite(y)):
            raise EstimatorError(f"y: expected {self.ny} finite readings "
                                 f"({', '.join(self.sensors.names)}), got {y.tolist()!r}")
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise EstimatorError(f"u: expected 2 finite torques [N m], got {u.tolist()!r}")
        predict = not self._first
        if self._kernel is not None:
            out = np.empty(self.nz)
            self._kernel(self.grid, self.A, self.B, self.K, self.C, self.D, self.bias,
                         self.z, y, u, predict, out)
            self.z = out
        else:
            self.z = self.reference_step(self.z, y, u, predict)
        self._first = False
        return self.z[:self.nx].copy()

    def _step_interval(self, y, u, dt):
        y = np.asarray(y, float)
        u = np.asarray(u, float)
        if y.shape != (self.ny,) or not np.all(np.isfinite(y)):
            raise EstimatorError(f"y: expected {self.ny} finite readings "
                                 f"({', '.join(self.sensors.names)}), got {y.tolist()!r}")
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise EstimatorError(f"u: expected 2 finite torques [N m], got {u.tolist()!r}")
        h, n = self.interval_steps(dt)
        K = self.K_gap[self.gap_periods(dt)]
        if self._first:
            n = 0
        if self._kernel_dt is not None:
            out = np.empty(self.nz)
            self._kernel_dt(self.grid, self.dts, self.A_dt, self.B_dt, K, self.C,
                            self.D, self.bias, self.z, y, u, h, n, out)
            self.z = out
        else:
            self.z = self.reference_step(self.z, y, u, n > 0, dt=h, n=n, K=K)
        self._first = False
        return self.z[:self.nx].copy()

    def interval_steps(self, dt: float) -> tuple[float, int]:
        """How an interval ``dt`` [s] is predicted: ``(h, n)``, n predictions of h [s] each.

        Inside :attr:`dt_band`: one of ``dt``. Below it: one of the band's lower edge.
        Beyond it (samples lost on the way): ``n = ceil(dt / hi)`` predictions of ``dt / n``
        (each inside the band), at most :attr:`MAX_PREDICTIONS`; a longer gap is predicted
        as ``MAX_PREDICTIONS`` band edges (the torque of the sample held throughout: the
        newest the estimator knows).
        """
        lo, hi = self.dts[0], self.dts[-1]
        if dt <= hi:
            return max(float(dt), lo), 1
        n = min(int(math.ceil(dt / hi - 1e-12)), self.MAX_PREDICTIONS)
        return min(float(dt) / n, hi), n

    def gap_periods(self, dt: float) -> int:
        """The gap of an interval ``dt`` [s] in periods (its gain: ``K_gap[m]``), rounded,
        in [1, ``max_gap``]."""
        return min(max(int(round(float(dt) / self.dt)), 1), len(self.K_gap) - 1)

    def _dt_weights(self, h):
        """(j, wd): the interval-table cell and the weight of point j + 1 at ``h`` [s]."""
        d = self.dts
        h = min(max(float(h), d[0]), d[-1])
        j = min(max(int(np.searchsorted(d, h)) - 1, 0), len(d) - 2)
        return j, (h - d[j]) / (d[j + 1] - d[j])

    def reference_step(self, z, y, u, predict: bool = True, dt: float | None = None,
                       n: int = 1, K=None) -> np.ndarray:
        """The numpy step (the kernels' reference): the new z from z, y, u (``dt``: ``n``
        predictions over that interval [s] each, from the interval table; the schedule's
        weights taken before each; ``K`` (g, nz, ny) the gain schedule, default
        :attr:`K`)."""
        Ks = self.K if K is None else K
        i, w = self._weights(z[1])
        if predict:
            if dt is None:
                A = (1.0 - w) * self.A[i] + w * self.A[i + 1]
                B = (1.0 - w) * self.B[i] + w * self.B[i + 1]
                z = A @ z + B @ u
            else:
                j, wd = self._dt_weights(dt)
                for k in range(n):
                    if k:
                        i, w = self._weights(z[1])
                    A = ((1.0 - wd) * ((1.0 - w) * self.A_dt[j, i] + w * self.A_dt[j, i + 1])
                         + wd * ((1.0 - w) * self.A_dt[j + 1, i]
                                 + w * self.A_dt[j + 1, i + 1]))
                    B = ((1.0 - wd) * ((1.0 - w) * self.B_dt[j, i] + w * self.B_dt[j, i + 1])
                         + wd * ((1.0 - w) * self.B_dt[j + 1, i]
                                 + w * self.B_dt[j + 1, i + 1]))
                    z = A @ z + B @ u
        C = (1.0 - w) * self.C[i] + w * self.C[i + 1]
        K = (1.0 - w) * Ks[i] + w * Ks[i + 1]
        r = y - C @ z[:self.nx] - self.D @ u - self.bias
        return z + K @ r

    def kernel_arrays(self) -> tuple:
        """(grid, A, B, K, C, D, bias): the schedule as the kernel takes it."""
        return self.grid, self.A, self.B, self.K, self.C, self.D, self.bias

    def error_spectral_radius(self, theta2: float = 0.0) -> float:
        """Largest |eigenvalue| of the error map (I − K C) A at a design point θ2 [rad]
        (the nearest grid point): below 1, the estimate converges from any start."""
        i = int(np.argmin(np.abs(self.grid - abs(theta2))))
        Ca = np.hstack([self.C[i], np.zeros((self.ny, self.nz - self.nx))])
        return float(np.abs(np.linalg.eigvals((np.eye(self.nz) - self.K[i] @ Ca)
                                              @ self.A[i])).max())
