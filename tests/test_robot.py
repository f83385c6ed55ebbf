"""Planar two-link arm: Properties 1 and 2, Eqs. (5)-(6), linearity in a_d."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.robots.planar2 import PAPER_BODY

rng = np.random.default_rng(0)


@pytest.fixture(params=[False, True], ids=["no-gravity", "gravity"])
def robot(request):
    return mrmjax.robots.PlanarTwoLink(gravity=request.param)


def _random(n):
    return jnp.asarray(rng.normal(size=n))


def test_paper_parameters(robot):
    ak, ad = robot.kinematic_params(PAPER_BODY), robot.dynamic_params(PAPER_BODY)
    np.testing.assert_allclose(ak, [1.0, 1.2])
    np.testing.assert_allclose(ad[:3], [1.61, 0.6, 0.36])
    if robot.gravity:
        np.testing.assert_allclose(ad[3:], [(0.5 + 1.0) * 9.81, 0.6 * 9.81])


def test_jacobian_is_derivative_of_kinematics(robot):
    ak = robot.kinematic_params(PAPER_BODY)
    for _ in range(5):
        q = _random(2)
        np.testing.assert_allclose(robot.jacobian(q, ak), jax.jacfwd(robot.forward_kinematics)(q, ak), atol=1e-13)


def test_joint_positions_by_hand(robot):
    """Shoulder at the origin, elbow l1 (cos q1, sin q1), then the task point X,
    with distinct lengths so that a swap shows."""
    q, ak = jnp.array([0.3, -1.1]), jnp.array([1.3, 0.7])
    elbow = [1.3 * np.cos(0.3), 1.3 * np.sin(0.3)]
    tip = [elbow[0] + 0.7 * np.cos(-0.8), elbow[1] + 0.7 * np.sin(-0.8)]
    pts = robot.joint_positions(q, ak)
    np.testing.assert_allclose(pts, [[0.0, 0.0], elbow, tip], atol=1e-15)
    np.testing.assert_allclose(pts[-1], robot.forward_kinematics(q, ak), atol=1e-15)


def test_kinematic_regressor(robot):
    """Eq. (6): J(q; a_k) q̇ = Y_k(q, q̇) a_k for any a_k."""
    for _ in range(5):
        q, qd, ak = _random(2), _random(2), _random(2)
        np.testing.assert_allclose(robot.jacobian(q, ak) @ qd, robot.kinematic_regressor(q, qd) @ ak, atol=1e-13)


def test_property1_skew_symmetry(robot):
    """ξᵀ(Ṁ − 2C)ξ = 0, Ṁ along q̇ by forward-mode AD."""
    ad = robot.dynamic_params(PAPER_BODY)
    for _ in range(5):
        q, qd, xi = _random(2), _random(2), _random(2)
        _, mdot = jax.jvp(lambda q_: robot.inertia(q_, ad), (q,), (qd,))
        assert abs(xi @ (mdot - 2 * robot.coriolis(q, qd, ad)) @ xi) < 1e-12


def test_property2_regressor(robot):
    """Eq. (3): M q̈_r + C q̇_r + G = Y_d(q, q̇, q̇_r, q̈_r) a_d, for any a_d."""
    for _ in range(5):
        q, qd, qdr, qddr, ad = _random(2), _random(2), _random(2), _random(2), _random(robot.n_d)
        lhs = robot.inertia(q, ad) @ qddr + robot.coriolis(q, qd, ad) @ qdr + robot.gravity_torque(q, ad)
        np.testing.assert_allclose(lhs, robot.dynamic_regressor(q, qd, qdr, qddr) @ ad, atol=1e-12)


def test_regressor_is_parameter_jacobian(robot):
    """The torque is linear in a_d, so Y_d is its autodiff Jacobian."""
    q, qd, qdr, qddr = _random(2), _random(2), _random(2), _random(2)

    def torque(ad):
        return robot.inertia(q, ad) @ qddr + robot.coriolis(q, qd, ad) @ qdr + robot.gravity_torque(q, ad)

    ad = robot.dynamic_params(PAPER_BODY)
    np.testing.assert_allclose(jax.jacfwd(torque)(ad), robot.dynamic_regressor(q, qd, qdr, qddr), atol=1e-12)


def test_inertia_positive_definite(robot):
    ad = robot.dynamic_params(PAPER_BODY)
    for q2 in np.linspace(-np.pi, np.pi, 9):
        assert np.all(np.linalg.eigvalsh(robot.inertia(jnp.array([0.3, q2]), ad)) > 0)


def test_unknown_robot():
    with pytest.raises(ValueError, match="robot.model"):
        mrmjax.robots.get("scara")
