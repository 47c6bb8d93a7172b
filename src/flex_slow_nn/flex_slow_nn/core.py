"""Slow-subsystem (rigid-motion) controllers, ROS-free.

Two slow controllers share one interface, ``reset()`` and
``step(state, reference, dt) -> u_bar`` (slow torque, shape (2,), [N m]):

- `NNController`: the SNHC slow part of Subudhi & Morris, the two-layer neural-network
  controller of Lewis, Yesildirek & Liu (1996) with its robustifying term and the
  weight-tuning law with e-modification (leakage ``kappa``).
- `ComputedTorqueController`: the SCLC slow part, inverse dynamics on the slow model.

Conventions follow the paper: ``theta`` link angles [rad], ``e = theta_d - theta`` tracking
error [rad], ``e_dot = theta_d_dot - theta_dot`` [rad/s], ``e_f = e_dot + Lambda e``
filtered error [rad/s], ``u_bar`` slow torque [N m]. ``state`` is duck-typed (``.theta``,
``.theta_dot``, the MEASURED link angles and velocities) and so is ``reference``
(``.pos``, ``.vel``, ``.acc``); nothing here imports ROS or the plant package.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import expit

__all__ = [
    "DEFAULT_V_INIT",
    "N_INPUTS",
    "ComputedTorqueController",
    "NNController",
    "NNGains",
    "hidden_layer",
    "nn_input",
    "nn_output",
    "sigmoid",
    "tuning_rate",
]

N_JOINTS = 2
#: The NN input layouts of :class:`NNGains` (``inputs``).
NN_INPUTS = ("paper", "no_theta_d")
N_INPUTS = 1 + 5 * N_JOINTS
"""Length of the NN input x = [1, e, e_dot, theta_d, theta_d_dot, theta_d_ddot] (11)."""

DEFAULT_V_INIT = 0.5
"""Standard deviation of the entries of a random V̂(0) when a seed is given without a scale.

The inputs of the paper scenario reach |theta_d| ≈ 1.6 rad, |theta_d_dot| ≈ 0.6 rad/s,
|theta_d_ddot| ≈ 0.5 rad/s² with the bias 1, so ||x|| ≈ 2 and V̂(0)^T x has a standard
deviation of about 1: the sigmoids start distinct and in their active range
(sigma' ≥ 0.1 over ±2), neither identical nor saturated."""


def _check(value, name, shape=(), *, positive=False, nonnegative=False, integer=False,
           broadcast=False):
    """Convert ``value`` to finite float data and validate it.

    Parameters
    ----------
    value : array_like
        The value to check.
    name : str
        Argument name used in the error message.
    shape : tuple of int, optional
        Required shape; ``()`` (default) asks for a scalar and returns a Python ``float``.
    positive, nonnegative : bool, optional
        Require every entry to be > 0 (or >= 0).
    integer : bool, optional
        Require an integral scalar; an ``int`` is returned.
    broadcast : bool, optional
        Accept a scalar and broadcast it to ``shape``.

    Returns
    -------
    float, int or numpy.ndarray
        The validated value (a new float64 array for non-scalar shapes).

    Raises
    ------
    ValueError
        If the value is not numeric, has the wrong shape, is not finite or breaks the
        requested bound. The message starts with the argument's name.
    """
    shape = tuple(shape)
    expected = "a scalar" if shape == () else f"an array of shape {shape}"
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be {expected} of finite numbers, got {value!r}") from None
    if broadcast and arr.ndim == 0:
        arr = np.full(shape, float(arr))
    if arr.shape != shape:
        raise ValueError(f"{name} must be {expected}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    if positive and not np.all(arr > 0.0):
        raise ValueError(f"{name} must be > 0, got {arr.tolist()}")
    if nonnegative and not np.all(arr >= 0.0):
        raise ValueError(f"{name} must be >= 0, got {arr.tolist()}")
    if integer:
        if arr.ndim != 0 or arr != np.round(arr):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        return int(arr)
    return float(arr) if arr.ndim == 0 else arr


def sigmoid(z):
    """Logistic function 1 / (1 + exp(-z)), numerically safe for any finite or infinite z.

    Parameters
    ----------
    z : array_like
        Argument (dimensionless).

    Returns
    -------
    numpy.ndarray
        Values in [0, 1], same shape as ``z`` (`scipy.special.expit`).
    """
    return expit(np.asarray(z, dtype=float))


@dataclass(frozen=True)
class NNGains:
    """Gains of the neural-network slow controller (defaults: the paper's values).

    Parameters
    ----------
    K_D : float or sequence of 2 floats
        Diagonal of the PD gain on the filtered error [N m s/rad]. Paper: diag(2.5, 2.5).
    K_z : float or sequence of 2 floats
        Diagonal of the robust-term gain [N m s/rad per unit of ||Z||_F + Z_M].
        Paper: diag(15, 15).
    Lambda : float or sequence of 2 floats
        Diagonal of the filtered-error gain in e_f = e_dot + Lambda e [1/s].
        Paper: diag(1.5, 1.5).
    Z_M : float
        Bound on the ideal weights' Frobenius norm used in the robust term
        (dimensionless). Paper: 50.
    F : float
        Output-layer learning rate, F = F I (scalar times identity), >= 0. Paper: 12.
    G : float
        Hidden-layer learning rate, G = G I, >= 0. Paper: 12. With F = G = 0 and zero
        initial weights the controller is its PD + robust term alone.
    kappa : float
        e-modification (leakage) gain, >= 0 (0 switches the leakage off). Paper: 1e-6.
    hidden : int
        Number of sigmoid hidden units (a bias unit is added). Paper: 10.
    v_init : float
        Standard deviation of the random initial input-layer weights V̂(0) (entries
        i.i.d. normal, drawn from the controller's seed), >= 0. Paper: 0 (weights start at
        zero, and then the hidden units stay identical: one neuron). Ŵ(0) = 0 always, so
        f̂ = 0 at the start and the first torque is the PD + robust term in every case.
    inputs : {'paper', 'no_theta_d'}
        The network input: the paper's x (default), or x with the absolute desired angles
        θ_d replaced by zeros (an ablation of the study: does the absolute θ_d drive the
        weights?).

    Raises
    ------
    ValueError
        If a gain is not finite, not > 0 (``kappa``, ``F``, ``G`` >= 0), has the wrong length, or
        ``hidden`` is not a positive integer; the message names the field.

    Notes
    -----
    Diagonal gains are stored as tuples of two floats; a scalar is broadcast to both
    joints. With the paper's values the effective damping on e_f is at least
    K_D + K_z Z_M = 752.5 N m s/rad.
    """

    K_D: tuple = (2.5, 2.5)
    K_z: tuple = (15.0, 15.0)
    Lambda: tuple = (1.5, 1.5)
    Z_M: float = 50.0
    F: float = 12.0
    G: float = 12.0
    kappa: float = 1e-6
    hidden: int = 10
    v_init: float = 0.0
    inputs: str = "paper"

    def __post_init__(self):
        if self.inputs not in NN_INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(NN_INPUTS)}, got "
                             f"{self.inputs!r}")
        for field in ("K_D", "K_z", "Lambda"):
            arr = _check(getattr(self, field), field, (N_JOINTS,), positive=True,
                         broadcast=True)
            object.__setattr__(self, field, tuple(float(v) for v in arr))
        object.__setattr__(self, "Z_M", _check(self.Z_M, "Z_M", positive=True))
        for field in ("F", "G"):  # 0: the network does not learn (the PD ablation)
            object.__setattr__(self, field, _check(getattr(self, field), field,
                                                   nonnegative=True))
        object.__setattr__(self, "kappa", _check(self.kappa, "kappa", nonnegative=True))
        object.__setattr__(self, "v_init", _check(self.v_init, "v_init", nonnegative=True))
        object.__setattr__(self, "hidden",
                           _check(self.hidden, "hidden", positive=True, integer=True))


def nn_input(e, e_dot, theta_d, theta_d_dot, theta_d_ddot):
    """Assemble the NN input vector.

    Parameters
    ----------
    e, e_dot : array_like, shape (2,)
        Tracking error [rad] and its rate [rad/s].
    theta_d, theta_d_dot, theta_d_ddot : array_like, shape (2,)
        Desired link angles [rad], velocities [rad/s], accelerations [rad/s^2].

    Returns
    -------
    numpy.ndarray, shape (11,)
        ``x = [1, e1, e2, e_dot1, e_dot2, theta_d1, theta_d2, theta_d_dot1, theta_d_dot2,
        theta_d_ddot1, theta_d_ddot2]`` (mixed units as listed; the leading 1 is the bias).
    """
    return np.concatenate(([1.0], e, e_dot, theta_d, theta_d_dot, theta_d_ddot)).astype(float)


def hidden_layer(V, x):
    """Hidden-layer output with bias unit and its Jacobian.

    Parameters
    ----------
    V : numpy.ndarray, shape (11, L)
        Input-layer weights (L hidden units).
    x : numpy.ndarray, shape (11,)
        NN input (see `nn_input`).

    Returns
    -------
    sigma_hat : numpy.ndarray, shape (L + 1,)
        ``[1; sigmoid(V^T x)]``.
    sigma_hat_prime : numpy.ndarray, shape (L + 1, L)
        Jacobian of ``sigma_hat`` with respect to ``V^T x``: a zero row (bias unit) on top
        of ``diag(sigma) (I - diag(sigma))``.
    """
    sig = sigmoid(V.T @ x)
    sigma_hat = np.concatenate(([1.0], sig))
    sigma_hat_prime = np.vstack((np.zeros((1, sig.size)), np.diag(sig * (1.0 - sig))))
    return sigma_hat, sigma_hat_prime


def nn_output(W, V, x):
    """NN estimate f_hat(x) = W^T sigma_hat(V^T x) [N m].

    Parameters
    ----------
    W : numpy.ndarray, shape (L + 1, 2)
        Output-layer weights (row 0 multiplies the bias unit).
    V : numpy.ndarray, shape (11, L)
        Input-layer weights (row 0 multiplies the bias input).
    x : numpy.ndarray, shape (11,)
        NN input (see `nn_input`).

    Returns
    -------
    numpy.ndarray, shape (2,)
        The estimate of the unknown slow dynamics [N m].
    """
    sigma_hat, _ = hidden_layer(V, x)
    return W.T @ sigma_hat


def _hidden(V, x):
    """(pre-activation V^T x, sigma_hat (L + 1,), diagonal of sigma' (L,)): unchecked."""
    a = V.T @ x
    sig = expit(a)
    return a, np.concatenate(([1.0], sig)), sig * (1.0 - sig)


def _rate(W, V, x, e_f, gains, hidden=None):
    """Unchecked weight rates; see `tuning_rate` (``hidden``: `_hidden(V, x)` if known).

    sigma_hat' is a zero row on top of diag(d), d = sigma (1 - sigma), so
    sigma_hat' V^T x = [0; d * (V^T x)] and sigma_hat'^T W e_f = d * (W[1:] e_f).
    """
    a, sigma_hat, d = _hidden(V, x) if hidden is None else hidden
    norm_ef = math.sqrt(e_f[0] * e_f[0] + e_f[1] * e_f[1])
    jac = np.concatenate(([0.0], d * a))
    W_dot = gains.F * (np.outer(sigma_hat - jac, e_f) - gains.kappa * norm_ef * W)
    V_dot = gains.G * (np.outer(x, d * (W[1:] @ e_f)) - gains.kappa * norm_ef * V)
    return W_dot, V_dot


def tuning_rate(W, V, x, e_f, gains):
    """Weight-tuning law of Lewis, Yesildirek & Liu (1996) (the paper's eq. 40).

    ``W_dot = F sigma_hat e_f^T - F sigma_hat' V^T x e_f^T - kappa F ||e_f|| W``,
    ``V_dot = G x (sigma_hat'^T W e_f)^T - kappa G ||e_f|| V``,
    with ``sigma_hat, sigma_hat'`` from `hidden_layer` and F = F I, G = G I.

    Parameters
    ----------
    W : array_like, shape (L + 1, 2)
        Output-layer weights.
    V : array_like, shape (11, L)
        Input-layer weights.
    x : array_like, shape (11,)
        NN input (see `nn_input`).
    e_f : array_like, shape (2,)
        Filtered tracking error [rad/s].
    gains : NNGains
        Learning rates ``F``, ``G``, leakage ``kappa`` and ``hidden`` (= L).

    Returns
    -------
    W_dot : numpy.ndarray, shape (L + 1, 2)
        Rate of the output-layer weights [1/s].
    V_dot : numpy.ndarray, shape (11, L)
        Rate of the input-layer weights [1/s].

    Raises
    ------
    ValueError
        If an array has the wrong shape or is not finite (the message names it).

    Notes
    -----
    Every term carries a factor e_f, so the rates vanish exactly when ``e_f == 0``: the
    e-modification leakage freezes the weights then, it does not make them decay.

    The two Jacobian terms cancel in the weighted weight energy, so along the flow
    ``d/dt [(||W||_F^2 / F + ||V||_F^2 / G) / 2] = e_f^T W^T sigma_hat
    - kappa ||e_f|| ||Z||_F^2``. As ``||sigma_hat|| < sqrt(L + 1)``, with F = G the norm
    ``||Z||_F`` never grows beyond ``max(||Z(0)||_F, sqrt(L + 1) / kappa)`` (continuous
    time; about 3.3e6 with the paper's kappa = 1e-6, i.e. no practical bound).
    """
    if not isinstance(gains, NNGains):
        raise TypeError(f"gains must be an NNGains, got {type(gains).__name__}")
    n_hidden = gains.hidden
    W = _check(W, "W", (n_hidden + 1, N_JOINTS))
    V = _check(V, "V", (N_INPUTS, n_hidden))
    x = _check(x, "x", (N_INPUTS,))
    e_f = _check(e_f, "e_f", (N_JOINTS,))
    return _rate(W, V, x, e_f, gains)


def _check_dt(dt):
    """dt as a float, finite and > 0 (fast path for plain numbers)."""
    if isinstance(dt, float | int) and not isinstance(dt, bool) and math.isfinite(dt) \
            and dt > 0:
        return float(dt)
    return _check(dt, "dt", positive=True)


def _fast_check(value, name, shape):
    """As `_check` for an array of ``shape`` (fast path when it is already right)."""
    if isinstance(value, np.ndarray) and value.shape == shape and value.dtype == float \
            and np.isfinite(value).all():
        return value
    return _check(value, name, shape)


def _read_inputs(state, reference):
    """Validate the measured state and the reference; return them as arrays."""
    values = (state.theta, state.theta_dot, reference.pos, reference.vel, reference.acc)
    try:
        arr = np.array(values, dtype=float)
        if arr.shape == (5, N_JOINTS) and np.isfinite(arr).all():
            return tuple(arr)
    except (TypeError, ValueError):
        pass
    # Slow path: name the offending field.
    return (
        _check(state.theta, "state.theta", (N_JOINTS,)),
        _check(state.theta_dot, "state.theta_dot", (N_JOINTS,)),
        _check(reference.pos, "reference.pos", (N_JOINTS,)),
        _check(reference.vel, "reference.vel", (N_JOINTS,)),
        _check(reference.acc, "reference.acc", (N_JOINTS,)),
    )


class NNController:
    """Neural-network slow controller (SNHC slow part, after Lewis et al.).

    ``u_bar = f_hat(x) + K_D e_f - u_r``, ``u_r = -K_z (||Z||_F + Z_M) e_f``,
    ``f_hat(x) = W^T sigma_hat(V^T x)``, ``||Z||_F^2 = ||W||_F^2 + ||V||_F^2``, with the
    weights tuned on-line by `tuning_rate` (no off-line training).

    Parameters
    ----------
    gains : NNGains, optional
        Controller gains; the paper's values by default.
    seed : int, optional
        Seed of the random initial input-layer weights V̂(0) (``numpy.random.
        default_rng(seed)``, entries normal with standard deviation ``v_init``).
        Default: 0 when ``gains.v_init > 0``, else V̂(0) = 0.
    v_init : float, optional
        Overrides ``gains.v_init``; with a ``seed`` and ``gains.v_init == 0`` the default
        scale :data:`DEFAULT_V_INIT` is used (a seed asks for a random start).

    Notes
    -----
    **Discretisation of the tuning law.** The weights Z = (W, V) obey Z_dot = g(Z, s(t))
    with ``s = (x, e_f)`` known only at the samples t_k. At call k the weights are carried
    over [t_(k-1), t_k] (length ``dt``, the argument of that call) with Heun's explicit
    trapezoid rule

        Z_k = Z_(k-1) + dt/2 [g(Z_(k-1), s_(k-1)) + g(Z_(k-1) + dt g(Z_(k-1), s_(k-1)), s_k)],

    second-order accurate for s linear between samples. Then ``u_bar_k`` is computed with
    Z_k. This is causal: s_k is measured before ``u_bar_k`` is output, so the torque uses
    the weights that already include the current sample. On the first call after
    construction or `reset` there is no previous sample and the weights stay at their
    initial values (Ŵ(0) = 0), so that call returns exactly the PD plus robust term
    (K_D + K_z (‖V̂(0)‖_F + Z_M)) e_f.

    **Initial weights.** With V̂(0) = 0 (the paper's "weights start at zero") all hidden
    units start identical, and the tuning law treats them identically, so they stay
    identical: the hidden layer acts as a single sigmoid unit (plus bias) for the whole
    run. A random V̂(0) (``v_init > 0``) breaks that symmetry (Lewis et al. initialise V̂
    randomly and Ŵ at zero). `reset` restores the same initial weights (same seed).

    **Compiled step.** With ``compiled`` None (default) or True, `step` runs the numba
    kernel :func:`flex_slow_nn.kernels.nn_step` (about 10 µs instead of about 200 µs);
    ``compiled=False`` runs the numpy expressions of this module, the reference the tests
    hold the kernel to (equal to rounding level over whole runs).

    A non-finite or mis-shaped input raises ValueError naming the field and leaves the
    controller unchanged.
    """

    def __init__(self, gains: NNGains | None = None, seed: int | None = None,
                 v_init: float | None = None, compiled: bool | None = None):
        from . import kernels

        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        self._kernel = kernels.nn_step if (kernels.AVAILABLE if compiled is None
                                           else compiled) else None
        if gains is None:
            gains = NNGains()
        if not isinstance(gains, NNGains):
            raise TypeError(f"gains must be an NNGains, got {type(gains).__name__}")
        self._gains = gains
        self._K_D = np.asarray(gains.K_D)
        self._K_z = np.asarray(gains.K_z)
        self._Lambda = np.asarray(gains.Lambda)
        scale = gains.v_init if v_init is None else _check(v_init, "v_init", nonnegative=True)
        if seed is not None and scale == 0.0 and v_init is None:
            scale = DEFAULT_V_INIT
        if seed is None and scale > 0.0:
            seed = 0
        self._seed = None if seed is None else _check(seed, "seed", integer=True)
        self._v_scale = float(scale)
        if self._seed is None or self._v_scale == 0.0:
            self._V0 = np.zeros((N_INPUTS, gains.hidden))
        else:
            rng = np.random.default_rng(self._seed)
            self._V0 = self._v_scale * rng.standard_normal((N_INPUTS, gains.hidden))
        self.reset()

    def reset(self) -> None:
        """Restore the initial weights (Ŵ = 0, V̂ = V̂(0)) and forget the previous sample."""
        self._W = np.zeros((self._gains.hidden + 1, N_JOINTS))
        self._V = self._V0.copy()
        self._sq = None  # cached squared norms, keyed on the weight arrays' identity
        self._prev = None
        self._e_f = np.zeros(N_JOINTS)
        self._f_hat = np.zeros(N_JOINTS)
        self._u_bar = np.zeros(N_JOINTS)

    @property
    def gains(self) -> NNGains:
        """The controller's gains."""
        return self._gains

    @property
    def seed(self) -> int | None:
        """Seed of V̂(0) (None: V̂(0) = 0)."""
        return self._seed

    @property
    def v_init(self) -> float:
        """Standard deviation of the entries of V̂(0) (0: zero start)."""
        return self._v_scale if self._seed is not None else 0.0

    @property
    def W(self) -> np.ndarray:
        """Output-layer weights, shape (hidden + 1, 2) (a copy)."""
        return self._W.copy()

    @property
    def V(self) -> np.ndarray:
        """Input-layer weights, shape (11, hidden) (a copy)."""
        return self._V.copy()

    @property
    def e_f(self) -> np.ndarray:
        """Filtered error e_f of the last step [rad/s] (zeros before the first; a copy)."""
        return self._e_f.copy()

    def _squares(self):
        """(||W||_F², ||V||_F²) of the current weights, computed once per step (by the
        kernel's sums when compiled: the compiled chain's norms are the same floats)."""
        if self._sq is None or self._sq[0] is not self._W or self._sq[1] is not self._V:
            if self._kernel is not None:
                from .kernels import sq_norms_kernel

                w2, v2 = sq_norms_kernel(self._W, self._V)
            else:
                w, v = self._W.ravel(), self._V.ravel()
                w2, v2 = float(w @ w), float(v @ v)
            self._sq = (self._W, self._V, float(w2), float(v2))
        return self._sq[2], self._sq[3]

    @property
    def z_norm(self) -> float:
        """Weight norm ||Z||_F = sqrt(||W||_F^2 + ||V||_F^2) (dimensionless)."""
        w2, v2 = self._squares()
        return math.sqrt(w2 + v2)

    @property
    def w_norm(self) -> float:
        """Output-layer weight norm ||W||_F (dimensionless)."""
        return math.sqrt(self._squares()[0])

    @property
    def v_norm(self) -> float:
        """Input-layer weight norm ||V||_F (dimensionless)."""
        return math.sqrt(self._squares()[1])

    @property
    def f_hat(self) -> np.ndarray:
        """The NN estimate f_hat in u_bar of the last step [N m] (zeros before; a copy)."""
        return self._f_hat.copy()

    @property
    def u_bar(self) -> np.ndarray:
        """The slow torque of the last step [N m] (zeros before the first; a copy)."""
        return self._u_bar.copy()

    def hidden_spread(self, x) -> float:
        """Spread of the hidden units' outputs at the input ``x``: max − min of
        sigma(V^T x) (0: every hidden unit is the same neuron)."""
        sig = sigmoid(self._V.T @ _check(x, "x", (N_INPUTS,)))
        return float(sig.max() - sig.min())

    def step(self, state, reference, dt) -> np.ndarray:
        """Update the weights and return the slow torque.

        Parameters
        ----------
        state : object
            Measured state with ``.theta`` [rad] and ``.theta_dot`` [rad/s], shape (2,).
        reference : object
            Reference with ``.pos`` [rad], ``.vel`` [rad/s], ``.acc`` [rad/s^2], shape (2,).
        dt : float
            Time since the previous call [s], finite and > 0 (the control period).

        Returns
        -------
        numpy.ndarray, shape (2,)
            Slow torque u_bar [N m].

        Raises
        ------
        ValueError
            If ``dt`` or an input is non-finite or mis-shaped (state unchanged).
        FloatingPointError
            If the weight update overflows to non-finite values (state unchanged).
        """
        dt = _check_dt(dt)
        theta, theta_dot, pos, vel, acc = _read_inputs(state, reference)
        e = pos - theta
        e_dot = vel - theta_dot
        e_f = e_dot + self._Lambda * e
        g = self._gains
        x = nn_input(e, e_dot, pos if g.inputs == "paper" else 0.0 * pos, vel, acc)
        if self._kernel is not None:
            return self._step_compiled(x, e_f, dt)
        W, V = self._W, self._V
        if self._prev is not None:
            x_prev, e_f_prev, hid_prev = self._prev  # hid_prev = _hidden(V, x_prev)
            W_dot1, V_dot1 = _rate(W, V, x_prev, e_f_prev, g, hid_prev)
            W_pred, V_pred = W + dt * W_dot1, V + dt * V_dot1
            W_dot2, V_dot2 = _rate(W_pred, V_pred, x, e_f, g)
            W = W + 0.5 * dt * (W_dot1 + W_dot2)
            V = V + 0.5 * dt * (V_dot1 + V_dot2)
            if not (np.isfinite(W).all() and np.isfinite(V).all()):
                raise FloatingPointError("NN weight update produced non-finite weights")
        hid = _hidden(V, x)
        z_norm = np.sqrt(np.sum(W**2) + np.sum(V**2))
        u_r = -self._K_z * (z_norm + g.Z_M) * e_f
        f_hat = W.T @ hid[1]
        u_bar = f_hat + self._K_D * e_f - u_r
        self._W, self._V = W, V
        self._prev = (x, e_f, hid)
        self._e_f = e_f
        self._f_hat = f_hat
        self._u_bar = u_bar
        return u_bar

    def _step_compiled(self, x, e_f, dt):
        """`step` after the input checks, in the numba kernel (same equations)."""
        g = self._gains
        has_prev = self._prev is not None
        x_prev, e_f_prev = (self._prev[0], self._prev[1]) if has_prev else (x, e_f)
        W, V, u_bar, f_hat, _ = self._kernel(self._W, self._V, x_prev, e_f_prev, has_prev, x,
                                             e_f, dt, g.F, g.G, g.kappa, self._K_D,
                                             self._K_z, g.Z_M)
        if not (np.isfinite(W).all() and np.isfinite(V).all()):
            raise FloatingPointError("NN weight update produced non-finite weights")
        self._W, self._V = W, V
        self._prev = (x, e_f, None)
        self._e_f = e_f
        self._f_hat = f_hat
        self._u_bar = u_bar
        return u_bar


class ComputedTorqueController:
    """Computed-torque slow controller on the slow model (SCLC slow part).

    ``u_bar = (M11(theta, 0) + J)(theta_d_ddot + K_v e_dot + K_p e) + f1(theta, theta_dot)``
    with critically damped gains K_v = 2 omega_n, K_p = omega_n^2, so that on the slow
    model the tracking error obeys e_ddot + K_v e_dot + K_p e = 0.

    Parameters
    ----------
    slow_model : object
        Provides ``slow_mass(theta) -> (2, 2)`` (M11 + J [kg m^2]) and
        ``slow_bias(theta, theta_dot) -> (2,)`` (f1 [N m]), e.g.
        ``flex_plant_sim.singular.SingularPerturbation``.
    omega_n : float, optional
        Natural frequency of the error dynamics [rad/s], finite and > 0 (the SCLC set's
        value is ``flex_slow_nn.factory.SCLC_OMEGA_N``).
    compiled : bool or None
        When the slow model also provides ``slow_terms(theta, theta_dot) -> (Ms, f1)`` (one
        call for both, e.g. from the compiled plant), compute the torque in the kernel
        :func:`flex_slow_nn.kernels.ct_torque` (None: when numba works), the one the
        compiled control chain calls; False: the numpy expression below (the reference).

    Raises
    ------
    TypeError
        If ``slow_model`` lacks ``slow_mass`` or ``slow_bias``.
    ValueError
        If ``omega_n`` is not finite and > 0.
    """

    def __init__(self, slow_model, omega_n=4.0, compiled: bool | None = None):
        from . import kernels

        for method in ("slow_mass", "slow_bias"):
            if not callable(getattr(slow_model, method, None)):
                raise TypeError(f"slow_model must provide a callable .{method}()")
        self._model = slow_model
        self._omega_n = _check(omega_n, "omega_n", positive=True)
        if compiled and not kernels.AVAILABLE:
            raise RuntimeError("compiled=True needs numba (pip install numba)")
        terms = getattr(slow_model, "slow_terms", None)
        use = (kernels.AVAILABLE if compiled is None else bool(compiled)) and callable(terms)
        self._kernel = kernels.ct_torque_kernel if use else None

    @property
    def omega_n(self) -> float:
        """Natural frequency of the error dynamics [rad/s]."""
        return self._omega_n

    @property
    def K_p(self) -> float:
        """Position gain omega_n^2 [1/s^2]."""
        return self._omega_n**2

    @property
    def K_v(self) -> float:
        """Velocity gain 2 omega_n [1/s]."""
        return 2.0 * self._omega_n

    def reset(self) -> None:
        """No internal state: nothing to reset (kept for the common interface)."""

    def step(self, state, reference, dt) -> np.ndarray:
        """Return the slow torque for the measured state and the reference.

        Parameters
        ----------
        state : object
            Measured state with ``.theta`` [rad] and ``.theta_dot`` [rad/s], shape (2,).
        reference : object
            Reference with ``.pos`` [rad], ``.vel`` [rad/s], ``.acc`` [rad/s^2], shape (2,).
        dt : float
            Control period [s], finite and > 0 (validated, unused: the law is static).

        Returns
        -------
        numpy.ndarray, shape (2,)
            Slow torque u_bar [N m].

        Raises
        ------
        ValueError
            If an input, or the slow model's output, is non-finite or mis-shaped.
        """
        _check_dt(dt)
        theta, theta_dot, pos, vel, acc = _read_inputs(state, reference)
        e = pos - theta
        e_dot = vel - theta_dot
        if self._kernel is not None:
            Ms, f1 = self._model.slow_terms(theta, theta_dot)
            u = self._kernel(Ms, f1, acc, e, e_dot, self.K_p, self.K_v)
            if not (math.isfinite(u[0]) and math.isfinite(u[1])):
                _fast_check(Ms, "slow_model.slow_terms(theta, theta_dot)[0]",
                            (N_JOINTS, N_JOINTS))
                _fast_check(f1, "slow_model.slow_terms(theta, theta_dot)[1]", (N_JOINTS,))
                raise ValueError(f"u_bar: not finite ({u.tolist()})")
            return u
        mass = _fast_check(self._model.slow_mass(theta), "slow_model.slow_mass(theta)",
                           (N_JOINTS, N_JOINTS))
        bias = _fast_check(self._model.slow_bias(theta, theta_dot),
                           "slow_model.slow_bias(theta, theta_dot)", (N_JOINTS,))
        return mass @ (acc + self.K_v * e_dot + self.K_p * e) + bias
