"""The deformed arm's shape (flex_plant_sim.shape) and its RViz markers (.markers)."""

import subprocess
import sys

import numpy as np
import pytest

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.shape import arm_points, mode_coefficients, mode_shapes, rigid_points

RNG = np.random.default_rng(20240611)
MODELS = {m: ArmModel(ArmParams(modes=m)) for m in (1, 2, 3, 4)}


def rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def random_state(model, q_scale=0.02):
    """A state with joint angles anywhere and realistic modal coordinates (q ~ 1 cm)."""
    x = RNG.normal(0.0, 1.0, model.nx)
    x[model.slices["theta"]] = RNG.uniform(-np.pi, np.pi, 2)
    x[model.slices["q"]] = RNG.normal(0.0, q_scale, model.n)
    return x


def link_loads(model):
    """(M_t, J_t) of each link as ArmModel builds its mode sets."""
    p = model.params
    l, rho = p.length, p.rho
    return ((rho * l + p.m_p, rho * l**3 / 3.0 + p.m_p * l**2 + p.I_p + p.J_h),
            (p.m_p, p.I_p + p.J_h))


# ---------------------------------------------------------------------- mode shapes
@pytest.mark.parametrize("modes", [1, 2, 3, 4])
def test_mode_shapes_match_the_tabulated_ones_at_gauss_points_and_tip(modes):
    model = MODELS[modes]
    l = model.params.length
    for L in (model.link1, model.link2):
        # ModeSet evaluates A(cosh - cos) + B(sinh - sin) directly: its own rounding grows
        # like e^{βl} (A ≈ -B), so that is the tolerance (1e-13 for 2 modes).
        tol = 1e-14 * np.exp(L.beta.max() * l)
        phi, dphi = mode_shapes(L, L.x), mode_shapes(L, L.x, deriv=1)
        assert phi.shape == dphi.shape == L.phi.shape
        assert np.abs(phi - L.phi).max() <= tol * np.abs(L.phi).max()
        assert np.abs(dphi - L.dphi).max() <= tol * np.abs(L.dphi).max()
        tip = np.array([l])
        assert np.allclose(mode_shapes(L, tip)[0], L.phi_l, rtol=0, atol=tol)
        assert np.allclose(mode_shapes(L, tip, 1)[0], L.dphi_l, rtol=0, atol=10 * tol)
        # Clamped at the hub.
        hub = np.array([0.0])
        assert np.abs(mode_shapes(L, hub)).max() < 1e-14
        assert np.abs(mode_shapes(L, hub, 1)).max() < 1e-12
        ab = mode_coefficients(L)
        assert ab.shape == (modes, 2)
        assert np.allclose(mode_coefficients(L, l), ab, rtol=1e-13, atol=0)


@pytest.mark.parametrize("modes", [2, 4])
def test_mode_shapes_are_mass_orthonormal_on_an_independent_quadrature(modes):
    """∫ρφ_jφ_k + M_t φ_j(l)φ_k(l) + J_t φ_j'(l)φ_k'(l) = δ_jk on 200 points (not ModeSet's)."""
    model = MODELS[modes]
    l, rho = model.params.length, model.params.rho
    xg, wg = np.polynomial.legendre.leggauss(200)
    xs, ws = 0.5 * l * (xg + 1.0), 0.5 * l * wg
    for L, (M_t, J_t) in zip((model.link1, model.link2), link_loads(model), strict=True):
        phi = mode_shapes(L, xs)
        tip, slope = mode_shapes(L, [l])[0], mode_shapes(L, [l], 1)[0]
        mass = rho * (phi.T * ws) @ phi + M_t * np.outer(tip, tip) + J_t * np.outer(slope, slope)
        assert np.allclose(mass, np.eye(modes), atol=1e-9)
        assert np.all(tip > 0)  # the sign convention of ModeSet


def test_mode_shapes_reject_a_bad_derivative_order():
    with pytest.raises(ValueError, match="deriv"):
        mode_shapes(MODELS[2].link1, [0.1], deriv=2)


# ---------------------------------------------------------------------- arm points
@pytest.mark.parametrize("modes", [1, 2, 3, 4])
def test_tips_equal_the_model_tip_positions(modes):
    model = MODELS[modes]
    for _ in range(20):
        x = random_state(model)
        link1, link2 = arm_points(model, x, n_per_link=17)
        assert link1.shape == link2.shape == (17, 2)
        assert np.array_equal(link1[0], [0.0, 0.0])
        assert np.abs(link1[-1] - model.link1_tip_position(x)).max() < 1e-12
        assert np.abs(link2[0] - link1[-1]).max() < 1e-15
        assert np.abs(link2[-1] - model.tip_position(x)).max() < 1e-12


def test_points_follow_the_deflection_in_each_links_frame():
    """In link 1's frame the points are (x, v1(x)); in link 2's (after the elbow), (x, v2(x))."""
    model = MODELS[2]
    m, l = model.m, model.params.length
    x = random_state(model, q_scale=0.05)
    theta, q = x[:2], x[model.slices["q"]]
    xs = np.linspace(0.0, l, 9)
    link1, link2 = arm_points(model, x, n_per_link=9)
    local1 = link1 @ rot(theta[0])  # R(θ1)ᵀ p
    assert np.allclose(local1[:, 0], xs, atol=1e-14)
    assert np.allclose(local1[:, 1], mode_shapes(model.link1, xs) @ q[:m], atol=1e-14)
    beta2 = theta[0] + theta[1] + model.link1.dphi_l @ q[:m]
    local2 = (link2 - link1[-1]) @ rot(beta2)
    assert np.allclose(local2[:, 0], xs, atol=1e-14)
    assert np.allclose(local2[:, 1], mode_shapes(model.link2, xs) @ q[m:], atol=1e-14)


def test_joint_two_is_measured_from_link_ones_deformed_tip_tangent():
    model = MODELS[2]
    x = random_state(model, q_scale=0.05)
    link1, link2 = arm_points(model, x, n_per_link=4001)
    d1, d2 = link1[-1] - link1[-2], link2[1] - link2[0]
    slope1 = np.arctan2(d1[1], d1[0])
    start2 = np.arctan2(d2[1], d2[0])
    v1_slope = model.link1.dphi_l @ x[model.slices["q"]][: model.m]
    assert abs(v1_slope) > 0.01  # the test state does bend link 1

    def wrap(a):
        return abs(np.angle(np.exp(1j * a)))

    # Chord angles of the last/first segment are O(h) from the tangents: link 1 ends along
    # θ1 + atan v1'(l); link 2 starts along the model's β2 = θ1 + v1'(l) + θ2 (small-slope).
    assert wrap(slope1 - x[0] - np.arctan(v1_slope)) < 1e-3
    assert wrap(start2 - x[0] - v1_slope - x[1]) < 1e-3
    assert wrap(start2 - x[0] - x[1]) > 0.01  # not the rigid direction


def test_undeformed_links_are_straight_lines_of_length_l():
    model = MODELS[3]
    l = model.params.length
    x = random_state(model)
    x[model.slices["q"]] = 0.0
    link1, link2 = arm_points(model, x, n_per_link=11)
    for pts, angle in ((link1, x[0]), (link2, x[0] + x[1])):
        d = np.diff(pts, axis=0)
        assert np.allclose(np.hypot(d[:, 0], d[:, 1]), l / 10, rtol=0, atol=1e-15)
        assert np.allclose(np.arctan2(d[:, 1], d[:, 0]),
                           np.angle(np.exp(1j * angle)), atol=1e-12)
        assert np.isclose(np.linalg.norm(pts[-1] - pts[0]), l, rtol=0, atol=1e-15)
    # The rigid ghost is that arm whatever q is.
    bent = random_state(model)
    bent[:2] = x[:2]
    r1, r2 = rigid_points(model, bent, n_per_link=11)
    assert np.allclose(r1, link1, atol=1e-15) and np.allclose(r2, link2, atol=1e-15)
    assert not np.allclose(arm_points(model, bent, 11)[1], link2, atol=1e-3)


def test_rotating_theta1_rotates_every_point_and_mirroring_mirrors_it():
    model = MODELS[2]
    x = random_state(model, q_scale=0.05)
    base = np.vstack(arm_points(model, x))
    for phi in (0.3, -2.0, np.pi):
        xr = x.copy()
        xr[0] += phi
        assert np.allclose(np.vstack(arm_points(model, xr)), base @ rot(phi).T, atol=1e-14)
    # θ → −θ, q → −q mirrors the arm in the base x axis.
    xm = x.copy()
    xm[:2] *= -1.0
    xm[model.slices["q"]] *= -1.0
    assert np.allclose(np.vstack(arm_points(model, xm)), base * [1.0, -1.0], atol=1e-14)


def test_deflection_scale_exaggerates_the_bending_linearly():
    model = MODELS[2]
    x = random_state(model)
    theta1 = x[0]
    v1 = arm_points(model, x, 7)[0] @ rot(theta1)
    v1_x5 = arm_points(model, x, 7, deflection_scale=5.0)[0] @ rot(theta1)
    assert np.allclose(v1_x5[:, 1], 5.0 * v1[:, 1], atol=1e-15)
    assert np.abs(v1[:, 1]).max() > 1e-3
    r1, r2 = rigid_points(model, x, 7)
    z1, z2 = arm_points(model, x, 7, deflection_scale=0.0)
    assert np.allclose(z1, r1, atol=1e-15) and np.allclose(z2, r2, atol=1e-15)


def test_arm_points_reject_bad_input():
    model = MODELS[2]
    with pytest.raises(ValueError, match="n_per_link"):
        arm_points(model, np.zeros(model.nx), n_per_link=1)
    with pytest.raises(ValueError, match="expected shape"):
        arm_points(model, np.zeros(model.nx - 1))


def test_shape_module_imports_no_ros():
    code = ("import sys, flex_plant_sim.shape\n"
            "bad = [m for m in sys.modules if m.split('.')[0] == 'rclpy'"
            " or m.split('.')[0].endswith('_msgs')]\n"
            "print(bad)\nsys.exit(1 if bad else 0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


# ---------------------------------------------------------------------- markers
def _xy(points):
    return np.array([[p.x, p.y] for p in points])


def test_marker_array_draws_the_arm_with_stable_ids_in_frame_base():
    from visualization_msgs.msg import Marker

    from flex_msgs_util.bag import serialize
    from flex_plant_sim.markers import MARKER_IDS, NAMESPACE, POINTS_PER_LINK, arm_marker_array

    model = MODELS[2]
    x = random_state(model, q_scale=0.05)
    stamp_ns = 12_345_678_901
    arr = arm_marker_array(model, x, stamp_ns)
    ms = arr.markers
    assert [m.id for m in ms] == [0, 1, 2, 3, 4] == sorted(MARKER_IDS.values())
    assert [m.type for m in ms] == [Marker.LINE_STRIP, Marker.LINE_STRIP, Marker.SPHERE_LIST,
                                    Marker.SPHERE, Marker.LINE_STRIP]
    for m in ms:
        assert m.ns == NAMESPACE == "flexarm"
        assert m.header.frame_id == "base"
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12, 345_678_901)
        assert m.action == Marker.ADD and not m.frame_locked
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 0)
        assert m.pose.orientation.w == 1.0
        assert all(p.z == 0.0 for p in m.points)
        assert m.scale.x > 0 and 0 < m.color.a <= 1
    link1, link2 = arm_points(model, x, POINTS_PER_LINK)
    by = {name: ms[i] for name, i in MARKER_IDS.items()}
    assert np.array_equal(_xy(by["link1"].points), link1)
    assert np.array_equal(_xy(by["link2"].points), link2)
    assert np.allclose(_xy(by["joints"].points), [[0.0, 0.0], model.link1_tip_position(x)],
                       atol=1e-12)
    pay = by["payload"].pose.position
    assert np.allclose([pay.x, pay.y], model.tip_position(x), atol=1e-12)
    r1, r2 = rigid_points(model, x)
    assert np.allclose(_xy(by["rigid"].points), [r1[0], r1[-1], r2[-1]], atol=1e-15)
    assert by["rigid"].color.a < 0.5 <= by["link1"].color.a  # a faint ghost
    assert len(serialize(arr)) > 0  # a valid message


def test_marker_array_exaggeration_and_frame():
    from flex_plant_sim.markers import POINTS_PER_LINK, arm_marker_array

    model = MODELS[2]
    x = random_state(model)
    arr = arm_marker_array(model, x, 0, frame_id="world", deflection_scale=10.0)
    assert all(m.header.frame_id == "world" for m in arr.markers)
    link1, link2 = arm_points(model, x, POINTS_PER_LINK, deflection_scale=10.0)
    assert np.array_equal(_xy(arr.markers[0].points), link1)
    assert np.array_equal(_xy(arr.markers[1].points), link2)
    pay = arr.markers[3].pose.position
    assert np.allclose([pay.x, pay.y], link2[-1])
    assert not np.allclose([pay.x, pay.y], model.tip_position(x), atol=1e-3)
    r1, r2 = rigid_points(model, x)
    assert np.allclose(_xy(arr.markers[4].points)[-1], r2[-1])  # the ghost is not exaggerated


def test_the_marker_layout_gives_the_marker_array_as_bytes():
    """rclpy's serializer is the oracle: the layout's bytes decode to the typed array (as
    it reads after its own serialization: colors are float32 on the wire)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray

    from flex_plant_sim.markers import MarkerArrayLayout, arm_marker_array

    rng = np.random.default_rng(7)
    for frame_id in ("base", "a_longer_frame_name"):
        layout = MarkerArrayLayout(frame_id)
        for model in MODELS.values():
            for scale in (1.0, 10.0):
                x = random_state(model, q_scale=0.05)
                stamp_ns = int(rng.integers(-10**12, 10**13))
                got = deserialize_message(layout.encode(model, x, stamp_ns, scale),
                                          MarkerArray)
                typed = arm_marker_array(model, x, stamp_ns, frame_id, scale)
                assert got == deserialize_message(serialize_message(typed), MarkerArray)
    # the values of one call never leak into the next
    model = MODELS[2]
    a = layout.encode(model, random_state(model), 1)
    b = layout.encode(model, np.zeros_like(random_state(model)), 1)
    assert a != b
    assert layout.encode(model, np.zeros_like(random_state(model)), 1) == b
