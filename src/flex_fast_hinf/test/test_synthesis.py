"""Tests for flex_fast_hinf.synthesis (H-infinity state feedback, weights).

Every numerical claim is checked against something computed another way: closed-form
textbook optima, brute-force minimisation, python-control's ``hinfsyn``/
``linfnorm`` (slycot), SciPy's ``solve_continuous_are`` and direct frequency-response
evaluation.
"""

import functools

import numpy as np
import pytest
import scipy.linalg as sla

control = pytest.importorskip("control")

from flex_fast_hinf.synthesis import (  # noqa: E402
    HinfSFResult,
    augment_weights,
    closed_loop_hinf_norm,
    hinf_sf_riccati,
    hinf_sf_riccati_are,
    hinf_sf_synthesis,
    measured_state_gain,
    tf_to_ss_siso,
)

# scalar plant  x' = a x + w + u,  z = [x; u]
B1_S, B2_S = [[1.0]], [[1.0]]
C1_S, D12_S = [[1.0], [0.0]], [[0.0], [1.0]]
# scalar plant with a cross term  z = [x; x + u]  (D12' C1 = 1)
C1_X = [[1.0], [1.0]]


def _scalar_P(a, gamma):
    """Closed-form stabilising root of 2aP + 1 - (1 - gamma^-2) P^2 = 0 (None if none)."""
    e = 1.0 - gamma**-2
    if abs(e) < 1e-15:
        return -1.0 / (2 * a) if a < 0 else None
    disc = a * a + e
    if disc < 0:
        return None
    # the root making a - (1 - gamma^-2) P = -sqrt(disc) (the stabilising one)
    return (a + np.sqrt(disc)) / e


def _scalar_norm(a, k, c=0.0):
    """||T_zw||_inf of x' = (a + k) x + w, z = [x; c x + k x] (u = k x), by hand.

    T(s) = [1; c + k] / (s - a - k) is first order, so its peak is at s = 0.
    """
    if a + k >= 0:
        return np.inf
    return np.sqrt(1.0 + (c + k) ** 2) / abs(a + k)


def _random_plant(seed, n=4, nw=2, nu=2, nz1=3, cross=True):
    """Random generalised plant with D12 full column rank and (if cross) D12' C1 != 0."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    B1 = rng.standard_normal((n, nw))
    B2 = rng.standard_normal((n, nu))
    C1 = np.vstack([rng.standard_normal((nz1, n)),
                    0.5 * rng.standard_normal((nu, n)) if cross else np.zeros((nu, n))])
    D12 = np.vstack([np.zeros((nz1, nu)), np.eye(nu) + 0.3 * rng.standard_normal((nu, nu))])
    return A, B1, B2, C1, D12


def _stiff_weighted_plant(seed=1):
    """A stiff 4-dof lightly damped structure (30..3400 rad/s) with the paper's weights."""
    rng = np.random.default_rng(seed)
    w = np.array([30.0, 120.0, 980.0, 3400.0])
    T = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    Kf = T.T @ np.diag(w**2) @ T
    Df = T.T @ np.diag(0.02 * w) @ T
    A = np.block([[np.zeros((4, 4)), np.eye(4)], [-Kf, -Df]])
    Bu = np.vstack([np.zeros((4, 2)), rng.standard_normal((4, 2))])
    Bw = 0.01 * np.vstack([np.zeros((4, 8)), np.hstack([-Kf, -Df])])
    Cy = np.hstack([np.eye(4), np.zeros((4, 4))])
    Wt = tf_to_ss_siso([25.0, 0.0, 0.0], [1.0, 20.0, 100.0])
    Ws = tf_to_ss_siso([5.0], [1.0, 0.01])
    return augment_weights(A, Bw, Bu, Cy, Wt, Ws)


PLANTS = {
    "scalar_a=-1": (-1.0, B1_S, B2_S, C1_S, D12_S),
    "scalar_a=+1": (1.0, B1_S, B2_S, C1_S, D12_S),
    "scalar_cross": (0.0, B1_S, B2_S, C1_X, D12_S),
    "random_0": _random_plant(0),
    "random_1": _random_plant(1, n=5, nw=3, nu=2, nz1=2),
    "random_2": _random_plant(2, n=3, nw=1, nu=1, nz1=3, cross=False),
    "stiff_weighted": _stiff_weighted_plant(),
}


# --------------------------------------------------------------------------------------------
# textbook optima
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("a", [-1.0, -2.0])
def test_scalar_textbook_optimum_stable(a):
    r"""x' = a x + w + u, z = [x; u], a < 0:  gamma_opt = 1 / sqrt(1 + a^2).

    Riccati route.  B1 = B2 = 1, C1 = [1; 0], D12 = [0; 1], so Pi = 1, D12' C1 = 0 and the
    equation is 2 a P + 1 - (1 - gamma^-2) P^2 = 0.  Its roots are real iff the
    discriminant a^2 + 1 - gamma^-2 >= 0, i.e. gamma >= 1 / sqrt(1 + a^2); the Hamiltonian
    eigenvalues are +-sqrt(a^2 + 1 - gamma^-2), imaginary below that bound.  For
    1/sqrt(1+a^2) < gamma < 1 (c = gamma^-2 - 1 > 0) the stabilising root
    P = (-a - sqrt(a^2 - c)) / c is positive (a < 0), and for gamma >= 1 the root
    (a + sqrt(a^2 + 1 - gamma^-2)) / (1 - gamma^-2) is positive too.

    Closed-loop route (independent).  With u = -k x, T_zw(s) = [1; -k] / (s - a + k), a
    first-order lag, stable iff k > a, whose gain peaks at s = 0:
    ||T_zw||^2 = |T_zw(j0)|^2 = (1 + k^2) / (k - a)^2.  d/dk = 0 gives
    k (k - a) = 1 + k^2, i.e. k = -1/a (> 0 > a), and the value
    (1 + 1/a^2) / (1/a + a)^2 = 1 / (1 + a^2).  Static state feedback is optimal for the
    state-feedback H-infinity problem, so gamma_opt = 1 / sqrt(1 + a^2), attained by
    K = 1/a (at gamma = gamma_opt exactly the Hamiltonian has a double eigenvalue at 0 and
    the Riccati test rejects it: the admissible set is gamma > gamma_opt).
    """
    g_exact = 1.0 / np.sqrt(1.0 + a * a)
    # the closed-loop derivation, checked by brute force over k
    ks = np.linspace(a + 1e-3, a + 20.0, 200001)
    brute = np.sqrt(1 + ks**2) / (ks - a)
    assert brute.min() == pytest.approx(g_exact, rel=1e-6)
    assert ks[np.argmin(brute)] == pytest.approx(-1.0 / a, rel=1e-3)

    res = hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S)
    assert isinstance(res, HinfSFResult)
    assert res.ok, res.reason
    assert res.gamma_opt == pytest.approx(g_exact, rel=1e-3)
    assert g_exact <= res.gamma_opt <= g_exact * (1 + 1e-4) * (1 + 1e-9)
    assert res.gamma_lower < g_exact * (1 + 1e-9)
    assert res.gamma == pytest.approx(1.05 * res.gamma_opt, rel=1e-12)
    assert res.iterations > 5
    # design P against the closed-form root, K = -P, achieved norm by hand and by slycot
    assert res.P[0, 0] == pytest.approx(_scalar_P(a, res.gamma), rel=1e-9)
    assert res.K[0, 0] == pytest.approx(-res.P[0, 0], rel=1e-12)
    achieved = closed_loop_hinf_norm(a, B1_S, B2_S, C1_S, D12_S, res.K)
    assert achieved == pytest.approx(_scalar_norm(a, res.K[0, 0]), rel=1e-8)
    assert g_exact * (1 - 1e-9) <= achieved <= res.gamma
    # just below / above the optimum
    assert not hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, g_exact * (1 - 1e-3)).ok
    assert hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, g_exact * (1 + 1e-3)).ok


@pytest.mark.parametrize("a", [0.0, 0.5, 1.0])
def test_scalar_textbook_infimum_not_attained(a):
    r"""a >= 0: the infimum is gamma = 1 and it is not attained.

    With u = -k x (k > a for stability), ||T_zw||^2 = (1 + k^2)/(k - a)^2 and
    (1 + k^2) - (k - a)^2 = 1 - a^2 + 2 a k >= 1 + a^2 > 0 for k > a >= 0, so every
    stabilising gain gives a norm > 1, tending to 1 as k -> infinity.  In the Riccati
    equation, for gamma < 1 both roots of (gamma^-2 - 1) P^2 + 2 a P + 1 = 0 are negative or
    complex; at gamma = 1, P = -1/(2a) < 0 (no solution for a = 0); for gamma > 1 the
    positive root (a + sqrt(a^2 + e)) / e, e = 1 - gamma^-2, blows up as gamma -> 1+.
    """
    res = hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S)
    assert res.ok, res.reason
    assert res.gamma_opt == pytest.approx(1.0, rel=1e-3)
    assert res.gamma_opt > 1.0
    for g in (0.5, 0.99, 1.0):
        assert not hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, g).ok
    p_near = hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, 1.001)
    p_far = hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, 1.1)
    assert p_near.ok and p_far.ok
    assert p_near.P[0, 0] == pytest.approx(_scalar_P(a, 1.001), rel=1e-9)
    assert p_near.P[0, 0] > 5 * p_far.P[0, 0]  # P grows without bound as gamma -> 1+
    achieved = closed_loop_hinf_norm(a, B1_S, B2_S, C1_S, D12_S, res.K)
    assert 1.0 < achieved <= res.gamma
    assert achieved == pytest.approx(_scalar_norm(a, res.K[0, 0]), rel=1e-8)


@pytest.mark.parametrize("a", [-1.0, 0.0, 0.5, 2.0])
def test_scalar_cross_term_optimum(a):
    r"""x' = a x + w + u, z = [x; x + u] (D12' C1 = 1 != 0).

    With u = -k x: T_zw = [1; 1 - k] / (s - a + k), peak at s = 0, so
    ||T_zw||^2 = (1 + (1 - k)^2) / (k - a)^2.  Setting d/dk = 0:
    (1 - k)(a - 1) = 1, k = (a - 2)/(a - 1), which is stabilising (k > a) iff a < 1, and
    the minimum is 1 / (1 + (a - 1)^2).  So gamma_opt = 1 / sqrt(1 + (a - 1)^2) for a < 1,
    and for a >= 1 the infimum is 1 (as in the case without cross term), which is what
    the change of variables u~ = x + u, A~ = a - 1 predicts.
    """
    g_exact = 1.0 / np.sqrt(1.0 + (a - 1.0) ** 2) if a < 1 else 1.0
    if a < 1:
        ks = np.linspace(a + 1e-3, a + 40.0, 400001)
        brute = np.sqrt(1 + (1 - ks) ** 2) / (ks - a)
        assert brute.min() == pytest.approx(g_exact, rel=1e-6)
    res = hinf_sf_synthesis(a, B1_S, B2_S, C1_X, D12_S)
    assert res.ok, res.reason
    assert res.gamma_opt == pytest.approx(g_exact, rel=1e-3)
    achieved = closed_loop_hinf_norm(a, B1_S, B2_S, C1_X, D12_S, res.K)
    assert achieved == pytest.approx(_scalar_norm(a, res.K[0, 0], c=1.0), rel=1e-8)
    assert g_exact * (1 - 1e-9) <= achieved <= res.gamma


def _hinfsyn_closed_loop(A, B1, B2, C1, D12, eta=1e-4):
    """slycot's output-feedback hinfsyn with the state measured through small noise.

    Returns hinfsyn's gamma, its closed loop (a ``control.StateSpace``) and its ``rcond``
    (cached: the two hinfsyn tests walk the same candidates).
    """
    return _hinfsyn_cached(*(_key(m) for m in (A, B1, B2, C1, D12)), eta)


def _key(m):
    m = np.asarray(m, dtype=float)
    return m.shape, m.tobytes()


@functools.cache
def _hinfsyn_cached(A, B1, B2, C1, D12, eta):
    A, B1, B2, C1, D12 = (np.frombuffer(b).reshape(shape) for shape, b in (A, B1, B2, C1, D12))
    n, nw = B1.shape
    nu, nz = B2.shape[1], C1.shape[0]
    P = control.ss(
        A,
        np.hstack([B1, np.zeros((n, n)), B2]),
        np.vstack([C1, np.eye(n)]),
        np.block([[np.zeros((nz, nw + n)), D12],
                  [np.zeros((n, nw)), eta * np.eye(n), np.zeros((n, nu))]]),
    )
    _, CL, gam, rcond = control.hinfsyn(P, n, nu)
    return gam, CL, rcond


#: Candidate plants for the comparisons with hinfsyn: ``_random_plant(seed)`` for these
#: seeds. Seeds 3 and 7 are left out only for time: there sb10ad's scanning phase takes
#: 1 .. 225 s and more (measured on 2 shared cores; 0.05 .. 0.5 s on the others).
HINFSYN_CANDIDATES = tuple(s for s in range(26) if s not in (3, 7))
#: How many well-posed candidates the comparison needs: 10 of the 24 (20 of the 24 were well
#: posed with slycot 0.7.1 / control 0.10.2 on a machine where seed 5 is not).
HINFSYN_CASES = 10
#: A candidate is used when slycot's X- and Y-Riccati reciprocal condition numbers are at
#: least this, 100x the old fixed threshold 1e-10.  Measured on seeds 0..120: where sb10ad's
#: gamma iteration breaks down (its gamma below the state-feedback infimum) they are
#: 2e-17 .. 5e-15; on the cases it gets right, 7e-8 .. 5e-2 (one at 5e-10, left out).
HINFSYN_RCOND_MIN = 1e-8


def _hinfsyn_is_well_posed(rcond, CL):
    """Precondition for trusting hinfsyn's gamma: Riccatis far from singular, CL stable.

    The selection looks only at slycot's own output, never at our result, so it cannot
    hide a wrong optimum of ours; it keeps out the cases where sb10ad's gamma iteration
    breaks down (a singular X-Riccati, or a closed loop that is not internally stable, so
    that ``linfnorm`` is not an H-infinity norm). Which seeds those are depends on the
    machine's LAPACK and CPU (seed 5 passed on one machine, fails on another), hence the
    run-time choice.
    """
    return (min(rcond[2], rcond[3]) >= HINFSYN_RCOND_MIN
            and np.max(np.linalg.eigvals(CL.A).real) < 0)


def test_mimo_optimum_against_hinfsyn():
    """MIMO, D12' C1 != 0: gamma_opt against slycot's output-feedback ``hinfsyn``.

    hinfsyn needs D21 of full row rank, so the full state is measured with a small noise,
    y = x + eta v (v an extra disturbance that does not enter the state), eta = 1e-4.  The
    output-feedback optimum is >= the state-feedback one and tends to it as eta -> 0.

    The cases are chosen at run time: the first ``HINFSYN_CASES`` candidates on which
    hinfsyn is well posed (:func:`_hinfsyn_is_well_posed`), and the test asserts that
    enough were found.  Where sb10ad breaks down it reports a gamma below the
    state-feedback infimum (see ``test_hinfsyn_failure_is_caught_by_linfnorm``); which
    seeds do depends on the CPU (seed 5: X-Riccati rcond 1e-14 on one machine, fine on
    another), so no fixed list of seeds is well posed everywhere.

    On each case: hinfsyn's gamma and the measured norm of its closed loop are no lower
    than our optimum (an output feedback cannot beat the state-feedback optimum), and
    hinfsyn's gamma is no more than 2 % above it.  sb10ad's gamma iteration is only
    roughly converged, and how roughly depends on the machine too (seed 7: 2.5e-3 on one,
    9e-3 on another): on the 93 well-posed seeds of 0..120 its gap to our optimum was
    -6e-8 .. 1.1e-2, median 4e-5.  So the per-case bound is loose and the median gap is
    held to 1e-3: a systematic error of ours of 0.1 % fails it.  Our own gain achieves its
    gamma (norm measured with python-control).  Across seeds 0..120 no case the
    precondition keeps failed an assertion, and every case it left out with a gamma
    below our optimum would have.
    """
    gaps = []
    for seed in HINFSYN_CANDIDATES:
        plant = _random_plant(seed)
        gam_of, CL, rcond = _hinfsyn_closed_loop(*plant)
        if not _hinfsyn_is_well_posed(rcond, CL):
            continue
        cl_of = control.linfnorm(CL)[0]
        res = hinf_sf_synthesis(*plant, rtol=1e-7)
        assert res.ok, (seed, res.reason)
        assert res.gamma_opt <= gam_of * (1 + 1e-6), seed  # state feedback can do no worse
        assert res.gamma_opt <= cl_of * (1 + 1e-6), seed
        assert gam_of <= res.gamma_opt * (1 + 2e-2), seed
        achieved = closed_loop_hinf_norm(*plant, res.K)
        assert res.gamma_opt * (1 - 1e-6) <= achieved <= res.gamma * (1 + 1e-6), seed
        gaps.append(gam_of / res.gamma_opt - 1.0)
        if len(gaps) == HINFSYN_CASES:
            break
    assert len(gaps) == HINFSYN_CASES, (
        f"only {len(gaps)} of {len(HINFSYN_CANDIDATES)} candidates well posed for hinfsyn")
    assert np.median(gaps) <= 1e-3, gaps


def test_hinfsyn_failure_is_caught_by_linfnorm():
    """Where sb10ad breaks down its claimed gamma is wrong; the norm is not.

    On the candidates where hinfsyn reports a gamma below our state-feedback optimum
    (impossible for an output feedback; seeds 5, 10, 19, 20 with slycot 0.7.1 / control
    0.10.2 on one machine, seeds 3 and 10 on another), the achieved norm of its own closed
    loop, measured with linfnorm, is above it.  This is why designs are verified with the
    achieved norm, not a claim.  The fact is asserted on every candidate whose closed loop
    is internally stable; the test is skipped (after asserting it) on a machine where
    sb10ad breaks down on none of them.
    """
    below = []
    for seed in HINFSYN_CANDIDATES:
        plant = _random_plant(seed)
        gam_of, CL, _ = _hinfsyn_closed_loop(*plant)
        if np.max(np.linalg.eigvals(CL.A).real) >= 0:
            continue  # linfnorm of an unstable loop is no H-infinity norm
        res = hinf_sf_synthesis(*plant, rtol=1e-7)
        assert res.ok, (seed, res.reason)
        assert control.linfnorm(CL)[0] >= res.gamma_opt * (1 - 1e-6), seed
        if gam_of < res.gamma_opt * (1 - 1e-6):
            below.append(seed)
    if not below:
        pytest.skip("sb10ad claimed no gamma below the optimum on this machine")


# --------------------------------------------------------------------------------------------
# cross-check with solve_continuous_are, and the trap below the optimum
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PLANTS))
@pytest.mark.parametrize("factor", [1.01, 1.05, 2.0])
def test_riccati_agrees_with_solve_continuous_are(name, factor):
    plant = PLANTS[name]
    g_opt = hinf_sf_synthesis(*plant).gamma_opt
    r1 = hinf_sf_riccati(*plant, factor * g_opt)
    r2 = hinf_sf_riccati_are(*plant, factor * g_opt)
    assert r1.ok, r1.reason
    assert r2.ok, r2.reason
    assert np.linalg.norm(r1.P - r2.P) <= 1e-6 * np.linalg.norm(r2.P)
    assert np.linalg.norm(r1.K - r2.K) <= 1e-6 * np.linalg.norm(r2.K)
    assert np.isnan(r2.x1_cond) and np.isfinite(r1.x1_cond)


def test_are_trap_below_optimum_no_real_solution():
    """a = -1, gamma = 0.5 < 1/sqrt(2): no real solution, yet SciPy returns a matrix."""
    a, g = -1.0, 0.5
    try:
        X = sla.solve_continuous_are(
            np.array([[a]]), np.array([[1.0, 1.0]]), np.array([[1.0]]),
            np.diag([-g * g, 1.0]), s=np.zeros((1, 2)))
    except np.linalg.LinAlgError:  # pragma: no cover - would mean SciPy fixed the trap
        pytest.skip("this SciPy raises below the optimum")
    x = X[0, 0]
    scalar_residual = abs(2 * a * x + 1 - (1 - g**-2) * x * x)
    assert np.isfinite(x) and scalar_residual > 1e-3 * max(1.0, x * x)

    r1 = hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, g)
    r2 = hinf_sf_riccati_are(a, B1_S, B2_S, C1_S, D12_S, g)
    assert not r1.ok and "Hamiltonian" in r1.reason
    assert not r2.ok and r2.residual > 1e-3 and "Hamiltonian" in r2.reason


def test_are_trap_below_optimum_indefinite_solution():
    """a = 1, gamma = 0.9 < 1: SciPy returns a true ARE solution, but P < 0."""
    r1 = hinf_sf_riccati(1.0, B1_S, B2_S, C1_S, D12_S, 0.9)
    r2 = hinf_sf_riccati_are(1.0, B1_S, B2_S, C1_S, D12_S, 0.9)
    # (gamma^-2 - 1) P^2 + 2P + 1 = 0 has roots (-1 +- sqrt(1 - c)) / c, both negative
    c = 0.9**-2 - 1
    roots = (-1 + np.array([-1, 1]) * np.sqrt(1 - c)) / c
    assert np.all(roots < 0)
    assert np.min(np.abs(roots - r2.P[0, 0])) < 1e-9 * abs(r2.P[0, 0])
    assert r2.residual < 1e-12  # a genuine solution: the residual alone would accept it
    assert not r2.ok and "positive semidefinite" in r2.reason
    assert not r1.ok and "positive semidefinite" in r1.reason


def test_non_stabilising_solution_is_rejected():
    """a = -1, 1/sqrt(2) < gamma < 1: BOTH roots of the scalar ARE are positive.

    (gamma^-2 - 1) P^2 + 2 a P + 1 = 0 has roots P = (-a -+ sqrt(a^2 - c))/c, c = gamma^-2 - 1;
    both are > 0, both make A + B2 K = a - P Hurwitz and both have zero residual.  Only the
    smaller one is the stabilising solution (A + B2 K + gamma^-2 B1 B1' P = a + c P < 0);
    the acceptance checks must tell them apart.
    """
    from flex_fast_hinf.synthesis import DEFAULT_TOLERANCES, _assess

    a, g = -1.0, 0.8
    c = g**-2 - 1
    p_small, p_large = ((-a + np.array([-1.0, 1.0]) * np.sqrt(a * a - c)) / c)
    assert 0 < p_small < p_large and a - p_large < 0 and a + c * p_large > 0
    args = (np.array([[a]]), np.array(B1_S), np.array(B2_S), np.array(C1_S), np.array(D12_S), g)
    good = _assess(*args, np.array([[p_small]]), 1.0, 1.0, [], DEFAULT_TOLERANCES)
    bad = _assess(*args, np.array([[p_large]]), 1.0, 1.0, [], DEFAULT_TOLERANCES)
    assert good.ok, good.reason
    assert not bad.ok and bad.reason.startswith("P not stabilising"), bad.reason
    assert bad.residual < 1e-14 and bad.min_eig_P > 0 and bad.cl_abscissa < 0
    assert hinf_sf_riccati(a, B1_S, B2_S, C1_S, D12_S, g).P[0, 0] == pytest.approx(p_small)
    assert hinf_sf_riccati_are(a, B1_S, B2_S, C1_S, D12_S, g).P[0, 0] == pytest.approx(p_small)


@pytest.mark.parametrize("name", ["random_0", "random_1", "stiff_weighted"])
def test_both_methods_reject_below_optimum_mimo(name):
    plant = PLANTS[name]
    g_opt = hinf_sf_synthesis(*plant).gamma_opt
    for factor in (0.5, 0.98):
        r1 = hinf_sf_riccati(*plant, factor * g_opt)
        r2 = hinf_sf_riccati_are(*plant, factor * g_opt)
        assert not r1.ok
        assert not r2.ok  # caught by the residual / P >= 0 / Hamiltonian / stabilising checks


# --------------------------------------------------------------------------------------------
# properties of accepted designs (verified independently)
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PLANTS))
def test_accepted_design_properties(name):
    A, B1, B2, C1, D12 = (np.atleast_2d(np.asarray(M, float)) for M in PLANTS[name])
    res = hinf_sf_synthesis(A, B1, B2, C1, D12)
    assert res.ok, res.reason
    assert res.gamma_lower < res.gamma_opt <= res.gamma_lower * (1 + 1e-4) * (1 + 1e-12)
    achieved = closed_loop_hinf_norm(A, B1, B2, C1, D12, res.K)
    assert achieved <= res.gamma * (1 + 1e-6)
    assert achieved >= res.gamma_lower * (1 - 1e-6)  # nobody beats the infimum
    # the same norm from a dense frequency sweep (a lower bound on the true peak)
    A_cl, C_cl = A + B2 @ res.K, C1 + D12 @ res.K
    ws = np.concatenate([[0.0], np.logspace(-3, 5, 2000)])
    sweep = max(np.linalg.norm(C_cl @ np.linalg.solve(1j * w * np.eye(len(A)) - A_cl, B1), 2)
                for w in ws)
    assert sweep <= achieved * (1 + 1e-8)
    assert np.max(np.linalg.eigvals(A_cl).real) < 0
    # P solves the Riccati equation in its untransformed form (hinf_sf_riccati docstring)
    Pi = D12.T @ D12
    F = res.P @ B2 + C1.T @ D12
    terms = [A.T @ res.P, res.P @ A, C1.T @ C1, -F @ np.linalg.inv(Pi) @ F.T,
             res.gamma**-2 * res.P @ B1 @ B1.T @ res.P]
    ric = np.linalg.norm(sum(terms)) / sum(np.linalg.norm(t) for t in terms)
    assert ric < 1e-10
    np.testing.assert_allclose(res.K, -np.linalg.inv(Pi) @ F.T, rtol=1e-9,
                               atol=1e-12 * np.abs(res.K).max())
    np.testing.assert_array_equal(res.P, res.P.T)  # symmetrised
    eig_P = np.linalg.eigvalsh(res.P)
    if name == "stiff_weighted":
        # P >= 0; its smallest eigenvalues (velocity directions of 1e3 rad/s modes) sit at
        # the rounding level of ||P||: positive definite only in exact arithmetic
        assert eig_P[0] >= -1e-12 * eig_P[-1]
    else:
        assert eig_P[0] > 1e-8 * eig_P[-1]
    for extra in (1.0, 10.0):  # any accepted gamma above the optimum meets its bound
        g = res.gamma_opt * (1 + extra)
        assert closed_loop_hinf_norm(A, B1, B2, C1, D12,
                                     hinf_sf_riccati(A, B1, B2, C1, D12, g).K) <= g


def test_tolerances_are_applied():
    """Each acceptance tolerance is wired to its check (tightened, it rejects)."""
    plant = PLANTS["random_0"]
    g = 1.5 * hinf_sf_synthesis(*plant).gamma_opt
    schur, are = hinf_sf_riccati(*plant, g), hinf_sf_riccati_are(*plant, g)
    assert schur.ok and are.ok and schur.residual < 1e-12 and are.residual < 1e-12
    # imag_tol = 1 flags every eigenvalue (|Re lambda| <= |lambda|)
    tight = [
        (hinf_sf_riccati, "res_tol", schur.residual / 2, "residual"),
        (hinf_sf_riccati_are, "res_tol", are.residual / 2, "residual"),
        (hinf_sf_riccati, "cond_max", schur.x1_cond / 2, "X1"),
        (hinf_sf_riccati, "imag_tol", 1.0, "imaginary"),
        (hinf_sf_riccati_are, "imag_tol", 1.0, "imaginary"),
    ]
    for func, kw, value, word in tight:
        r = func(*plant, g, **{kw: value})
        assert not r.ok and word in r.reason, (func.__name__, kw, r.reason)
    assert hinf_sf_riccati_are(*plant, g, cond_max=1.0).ok  # no X1 in the ARE route


def test_synthesis_margin_and_failures():
    a = -1.0
    r0 = hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S, margin=0.0)
    r2 = hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S, margin=0.2)
    assert r0.gamma == r0.gamma_opt and r2.gamma == pytest.approx(1.2 * r2.gamma_opt)
    assert r0.P[0, 0] > r2.P[0, 0] > 0  # the margin trades attenuation for smaller gains
    # not stabilisable: an unstable mode that u cannot reach
    A = np.diag([1.0, -1.0])
    bad = hinf_sf_synthesis(A, np.eye(2), [[0.0], [1.0]], np.vstack([np.eye(2), [[0, 0]]]),
                            [[0.0], [0.0], [1.0]], gamma_max=1e3)
    assert not bad.ok and "no admissible gamma" in bad.reason and np.isnan(bad.gamma_opt)
    with pytest.raises(ValueError, match="rtol"):
        hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S, rtol=0)
    with pytest.raises(ValueError, match="gamma_max"):
        hinf_sf_synthesis(a, B1_S, B2_S, C1_S, D12_S, gamma_max=-1)


# --------------------------------------------------------------------------------------------
# LQR
# --------------------------------------------------------------------------------------------
# --------------------------------------------------------------------------------------------
# measured-state gain
# --------------------------------------------------------------------------------------------
def test_measured_state_gain():
    rng = np.random.default_rng(5)
    K = rng.standard_normal((2, 6))
    np.testing.assert_allclose(measured_state_gain(K, np.eye(6)), K, rtol=1e-14, atol=1e-14)
    idx = [0, 2, 5]
    L = np.eye(6)[idx]
    np.testing.assert_allclose(measured_state_gain(K, L), K[:, idx], rtol=1e-14, atol=1e-14)
    # general L: least-squares fit K_m = argmin ||K_m L - K||_F (lstsq, independent)
    L = rng.standard_normal((4, 6))
    Km_ls = np.linalg.lstsq(L.T, K.T, rcond=None)[0].T
    np.testing.assert_allclose(measured_state_gain(K, L), Km_ls, rtol=1e-10, atol=1e-12)
    # if K lies in the row space of L, K_m L reproduces K exactly
    K_in = rng.standard_normal((2, 4)) @ L
    np.testing.assert_allclose(measured_state_gain(K_in, L) @ L, K_in, atol=1e-10)
    with pytest.raises(ValueError, match=r"^L .*full row rank"):
        measured_state_gain(K, np.vstack([L[:2], L[0] + L[1]]))
    with pytest.raises(ValueError, match=r"^L .*full row rank"):
        measured_state_gain(K, np.eye(7, 6))
    with pytest.raises(ValueError, match=r"^L must .*\(p, n\)"):
        measured_state_gain(K, np.eye(3, 5))


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------
GOOD = _random_plant(0)


@pytest.mark.parametrize("func", [hinf_sf_riccati, hinf_sf_riccati_are])
@pytest.mark.parametrize(
    "index, bad, pattern",
    [
        (0, np.ones((4, 3)), r"^A must .*\(n, n\)"),
        (1, np.ones((3, 2)), r"^B1 must .*\(n, n_w\) = \(4, \*\)"),
        (2, np.ones((5, 2)), r"^B2 must .*\(n, n_u\) = \(4, \*\)"),
        (3, np.ones((5, 3)), r"^C1 must .*\(n_z, n\) = \(\*, 4\)"),
        (4, np.ones((5, 3)), r"^D12 must .*\(n_z, n_u\) = \(5, 2\)"),
        (4, np.ones((5, 2)), r"^D12 .*full column rank"),
        (1, np.full((4, 2), np.nan), r"^B1 .*finite"),
        (2, np.ones(4), r"^B2 must .*got shape \(1, 4\)"),
    ],
)
def test_riccati_input_checks(func, index, bad, pattern):
    args = list(GOOD)
    args[index] = bad
    with pytest.raises(ValueError, match=pattern):
        func(*args, 1.0)


def test_other_input_checks():
    with pytest.raises(ValueError, match="^gamma"):
        hinf_sf_riccati(*GOOD, 0.0)
    with pytest.raises(ValueError, match="^gamma"):
        hinf_sf_riccati(*GOOD, np.inf)
    with pytest.raises(ValueError, match="unknown tolerance"):
        hinf_sf_riccati(*GOOD, 1.0, res_tolerance=1e-3)
    with pytest.raises(ValueError, match=r"^K must .*\(n_u, n\) = \(2, 4\)"):
        closed_loop_hinf_norm(*GOOD, np.ones((4, 2)))
    A, B = np.eye(3), np.ones((3, 1))
    Wt = tf_to_ss_siso([25.0, 0.0, 0.0], [1.0, 20.0, 100.0])
    with pytest.raises(ValueError, match=r"^Cy must .*\(n_y, n\) = \(\*, 3\)"):
        augment_weights(A, B, B, np.ones((2, 4)), Wt, Wt)
    with pytest.raises(ValueError, match=r"^Ws"):
        augment_weights(A, B, B, np.ones((2, 3)), Wt, (1.0, 1.0))
    with pytest.raises(ValueError, match=r"^Wt B must .*\(k, 1\)"):
        augment_weights(A, B, B, np.ones((2, 3)), (Wt[0], Wt[1].T, Wt[2], Wt[3]), Wt)
    with pytest.raises(ValueError, match="improper"):
        tf_to_ss_siso([1.0, 0.0, 0.0], [1.0, 1.0])


# --------------------------------------------------------------------------------------------
# weights and the generalised plant
# --------------------------------------------------------------------------------------------
def test_tf_to_ss_siso():
    num, den = [25.0, 0.0, 0.0], [1.0, 20.0, 100.0]
    A, B, C, D = tf_to_ss_siso(num, den)
    assert A.shape == (2, 2) and B.shape == (2, 1) and C.shape == (1, 2) and D.shape == (1, 1)
    for s in (0.3j, 1j, 10j, 2.0 + 5j):
        val = (C @ np.linalg.solve(s * np.eye(2) - A, B) + D)[0, 0]
        assert val == pytest.approx(np.polyval(num, s) / np.polyval(den, s), rel=1e-12)
    A, B, C, D = tf_to_ss_siso([3.0], [2.0])  # static gain: no spurious state
    assert A.shape == (0, 0) and B.shape == (0, 1) and C.shape == (1, 0) and D[0, 0] == 1.5
    A, B, C, D = tf_to_ss_siso([0.0, 5.0], [0.0, 1.0, 0.01])  # leading zeros trimmed
    assert A.shape == (1, 1) and A[0, 0] == pytest.approx(-0.01)


@pytest.mark.parametrize(
    "wt, ws",
    [
        (([25.0, 0.0, 0.0], [1.0, 20.0, 100.0]), ([5.0], [1.0, 0.01])),  # the paper's
        (([2.0, 2.0], [1.0, 10.0]), ([1.0, 3.0], [1.0, 3.0, 2.0])),  # 1-state Wt, 2-state Ws
    ],
)
def test_augment_weights_frequency_response(wt, ws):
    rng = np.random.default_rng(11)
    n, nw, nu, ny = 4, 3, 2, 3
    A = rng.standard_normal((n, n)) - 2 * np.eye(n)
    Bw = rng.standard_normal((n, nw))
    Bu = rng.standard_normal((n, nu))
    Cy = rng.standard_normal((ny, n))
    Wt, Ws = tf_to_ss_siso(*wt), tf_to_ss_siso(*ws)
    kt, ks = len(wt[1]) - 1, len(ws[1]) - 1
    Ag, B1g, B2g, C1g, D12g = augment_weights(A, Bw, Bu, Cy, Wt, Ws)
    N = n + kt * nu + ks * ny
    assert Ag.shape == (N, N) and B1g.shape == (N, nw) and B2g.shape == (N, nu)
    assert C1g.shape == (nu + ny, N) and D12g.shape == (nu + ny, nu)
    # state order: [x, Wt on u1 (kt), Wt on u2 (kt), Ws on y1 (ks), Ws on y2, Ws on y3]
    np.testing.assert_array_equal(B2g[n:n + kt, 0], Wt[1][:, 0])
    np.testing.assert_array_equal(B2g[n:n + kt, 1], 0.0)
    np.testing.assert_array_equal(B2g[n + kt:n + 2 * kt, 1], Wt[1][:, 0])
    o = n + nu * kt
    for i in range(ny):
        np.testing.assert_array_equal(Ag[o + i * ks:o + (i + 1) * ks, :n],
                                      Ws[1] @ Cy[i:i + 1])
    # channel-by-channel check of the state order: z for y_i only sees the Ws copy of y_i
    for i in range(ny):
        block = C1g[nu + i, o:]
        assert np.count_nonzero(block[: i * ks]) == 0
        assert np.count_nonzero(block[(i + 1) * ks:]) == 0
    for s in (0.05j, 1j, 7j, 100j, 0.5 + 2j):
        Gg = C1g @ np.linalg.solve(s * np.eye(N) - Ag, np.hstack([B1g, B2g]))
        Gg[:, nw:] += D12g
        wt_s = np.polyval(wt[0], s) / np.polyval(wt[1], s)
        ws_s = np.polyval(ws[0], s) / np.polyval(ws[1], s)
        plant = Cy @ np.linalg.solve(s * np.eye(n) - A, np.hstack([Bw, Bu]))
        np.testing.assert_allclose(Gg[:nu, nw:], wt_s * np.eye(nu), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(Gg[:nu, :nw], 0.0, atol=1e-12)
        np.testing.assert_allclose(Gg[nu:, :nw], ws_s * plant[:, :nw], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(Gg[nu:, nw:], ws_s * plant[:, nw:], rtol=1e-9, atol=1e-10)
    # and the whole thing is a valid H-infinity problem (D12 full column rank, cross term)
    assert np.linalg.matrix_rank(D12g) == nu and np.abs(D12g.T @ C1g).max() > 0
    res = hinf_sf_synthesis(Ag, B1g, B2g, C1g, D12g)
    assert res.ok, res.reason
    assert closed_loop_hinf_norm(Ag, B1g, B2g, C1g, D12g, res.K) <= res.gamma
