"""Controllers: Eq. (27) against AD, the singularity-robust inverse, and the
spec's numbers for agent 4 of Simulation 2 at t = 0."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax._controller import kinematic_update_measured


def _signals(sc, t=0.0):
    """Per-agent inputs of the reference at the scenario's initial state."""
    p, s = sc.params, sc.state0
    d, _ = mrmjax.evaluate(p, s, jnp.asarray(t))
    lead = p.leader.derivatives(jnp.asarray(t), 1)
    x, xdot = mrmjax.measure(p, s)
    e = mrmjax.consensus_error(p.graph, x, lead[0])
    de = mrmjax.consensus_error(p.graph, xdot, lead[1])
    return p, s, d, e, de, xdot


def _qdd_r(sc, i, closed_form):
    p, s, d, e, de, xdot = _signals(sc)
    g, robot = p.gains, p.robot
    q, qd, ak, v = s.q[i], s.qd[i], s.ahat_k[i], s.vhat[i]
    dak = kinematic_update_measured(robot, q, qd, ak, xdot[i], g.gamma2)
    np.testing.assert_allclose(dak, d.ahat_k[i], atol=1e-12)
    ref = lambda q_, a_, v_, e_: mrmjax.reference_velocity(robot, q_, a_, v_, e_, g.k4, p.w0, p.mu0)[0]
    qdr, qddr = jax.jvp(ref, (q, ak, v, e[i]), (qd, dak, d.vhat[i], de[i]))
    if not closed_form:
        return qddr
    jhat, djhat = jax.jvp(robot.jacobian, (q, ak), (qd, dak))
    jinv, _ = mrmjax.sr_inverse(jhat, p.w0, p.mu0)
    return jinv @ (d.vhat[i] - g.k4 * de[i] - djhat @ qdr)  # Eq. (27)


def test_qdd_r_by_ad_equals_eq27_away_from_singularity(smooth_sim2):
    for i in range(4):
        w = abs(float(jnp.linalg.det(smooth_sim2.params.robot.jacobian(smooth_sim2.state0.q[i], smooth_sim2.state0.ahat_k[i]))))
        assert w > 0.5
        np.testing.assert_allclose(_qdd_r(smooth_sim2, i, False), _qdd_r(smooth_sim2, i, True), rtol=1e-10, atol=1e-10)


def test_agent4_inside_damped_zone(sim2):
    """Spec section 4: at t = 0 agent 4 is singular and (27) with the damped
    inverse is NOT the derivative. (27) gives ≈ (−16.3, −7.4) as the spec
    measured; the exact derivative, checked here by central finite differences
    along every signal, is (−25.25, 23.97) (the spec quotes (−131, 259), which
    this model does not reproduce: see the README)."""
    closed, exact = _qdd_r(sim2, 3, True), _qdd_r(sim2, 3, False)
    np.testing.assert_allclose(closed, [-16.3, -7.4], atol=0.3)
    p, s, d, e, de, xdot = _signals(sim2)
    g, robot, i = p.gains, p.robot, 3
    dak = d.ahat_k[i]
    ref = lambda u: mrmjax.reference_velocity(robot, s.q[i] + u * s.qd[i], s.ahat_k[i] + u * dak, s.vhat[i] + u * d.vhat[i],
                                              e[i] + u * de[i], g.k4, p.w0, p.mu0)[0]
    fd = (ref(1e-6) - ref(-1e-6)) / 2e-6
    np.testing.assert_allclose(exact, fd, rtol=1e-6)
    np.testing.assert_allclose(exact, [-25.25, 23.97], atol=0.01)
    assert np.linalg.norm(exact - closed) > 10


def test_sr_inverse_zones():
    j = jnp.array([[0.3, -1.2], [1.5, 0.4]])  # |det| = 1.92 > w0
    inv, w = mrmjax.sr_inverse(j, 0.5, 0.3)
    np.testing.assert_allclose(inv, np.linalg.inv(j), atol=1e-13)
    assert float(w) == pytest.approx(abs(np.linalg.det(j)))
    sing = jnp.array([[1.0, 2.0], [0.5, 1.0]])  # det = 0
    inv, w = mrmjax.sr_inverse(sing, 0.5, 0.3)
    assert np.all(np.isfinite(inv)) and float(w) == 0.0
    np.testing.assert_allclose(inv, sing.T @ np.linalg.inv(sing @ sing.T + 0.09 * np.eye(2)), atol=1e-13)
    # Continuous at the zone boundary w = w0.
    scale = lambda s: jnp.array([[1.0, 0.0], [0.0, s]])
    a, _ = mrmjax.sr_inverse(scale(0.5 - 1e-9), 0.5, 0.3)
    b, _ = mrmjax.sr_inverse(scale(0.5 + 1e-9), 0.5, 0.3)
    np.testing.assert_allclose(a, b, atol=1e-7)


def test_sr_inverse_gradient_finite_at_singularity():
    f = lambda q2: jnp.sum(mrmjax.sr_inverse(mrmjax.robots.PlanarTwoLink().jacobian(jnp.array([0.3, q2]), jnp.array([1.0, 1.2])), 0.5, 0.3)[0])
    assert np.isfinite(float(jax.grad(f)(0.0)))


def test_torque_closes_loop_property(sim2):
    """Eq. (32): with (29), M ṙ + C r = Y_d ã_d − α r along the true dynamics."""
    p, s = sim2.params, sim2.state0
    t = jnp.asarray(0.3)
    robot, g = p.robot, p.gains

    def r_of(state, t):
        d, aux = mrmjax.evaluate(p, state, t)
        lead = p.leader.derivatives(t, 1)
        x, xdot = mrmjax.measure(p, state)
        e = mrmjax.consensus_error(p.graph, x, lead[0])
        qdr = jax.vmap(lambda q, a, v, e_: mrmjax.reference_velocity(robot, q, a, v, e_, g.k4, p.w0, p.mu0)[0])(
            state.q, state.ahat_k, state.vhat, e)
        return state.qd - qdr

    d, aux = mrmjax.evaluate(p, s, t)
    r, rdot = jax.jvp(r_of, (s, t), (d, jnp.ones(())))
    for i in range(4):
        q, qd = s.q[i], s.qd[i]
        qdr = qd - r[i]
        qddr = d.qd[i] - rdot[i]
        yd = robot.dynamic_regressor(q, qd, qdr, qddr)
        lhs = robot.inertia(q, p.a_d[i]) @ rdot[i] + robot.coriolis(q, qd, p.a_d[i]) @ r[i]
        rhs = yd @ (s.ahat_d[i] - p.a_d[i]) - g.alpha * r[i]
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-8)
