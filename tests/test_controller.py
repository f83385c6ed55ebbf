"""Controllers: Eq. (27) against AD, the singularity-robust inverse, and the
spec's numbers for agent 4 of Simulation 2 at t = 0."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.laws.measured import kinematic_update_measured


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


def test_agent4_inside_damped_zone_spec_numbers():
    """Spec section 4: at t = 0 agent 4 is singular and (27) with the damped
    inverse is NOT the derivative: ≈ (−16.3, −7.4) against the exact
    (−131, 259), at the damping the spec measured with (w0 = 1e-2, μ0 = 0.1)."""
    sc = mrmjax.load_scenario("sim2", overrides={"singularity": {"w0": 1e-2, "mu0": 0.1}})
    np.testing.assert_allclose(_qdd_r(sc, 3, True), [-16.3, -7.4], atol=0.06)
    np.testing.assert_allclose(_qdd_r(sc, 3, False), [-131.0, 259.0], atol=0.5)


def test_agent4_exact_derivative_is_finite_difference(sim2):
    """At the default damping the exact derivative, by forward-mode AD, against a
    central difference of q̇_r along every measured signal."""
    closed, exact = _qdd_r(sim2, 3, True), _qdd_r(sim2, 3, False)
    p, s, d, e, de, xdot = _signals(sim2)
    g, robot, i = p.gains, p.robot, 3
    ref = lambda u: mrmjax.reference_velocity(robot, s.q[i] + u * s.qd[i], s.ahat_k[i] + u * d.ahat_k[i],
                                              s.vhat[i] + u * d.vhat[i], e[i] + u * de[i], g.k4, p.w0, p.mu0)[0]
    np.testing.assert_allclose(exact, (ref(1e-6) - ref(-1e-6)) / 2e-6, rtol=1e-6)
    np.testing.assert_allclose(exact, [-25.25, 23.97], atol=0.01)
    assert np.linalg.norm(exact - closed) > 10


def test_observer_field_by_hand(sim2):
    """Eqs. (8)-(9) written out per agent against the vector field."""
    p, s = sim2.params, sim2.state0
    t = 0.4
    a, b = np.asarray(p.graph.adjacency), np.asarray(p.graph.leader_access)
    xd0 = np.array([-0.5 * np.sin(t), 0.5 * np.cos(t)])
    v, xi = np.asarray(s.vhat), np.asarray(s.xi) + 0.3
    d, _ = mrmjax.evaluate(p, s.replace(xi=jnp.asarray(xi)), jnp.asarray(t))
    for i in range(4):
        vbar = sum(a[i, j] * (v[i] - v[j]) for j in range(4)) + b[i] * (v[i] - xd0)
        np.testing.assert_allclose(d.vhat[i], -(2.0 + 1) * v[i] - xi[i], atol=1e-13)
        np.testing.assert_allclose(d.xi[i], 8.0 * vbar + 5.0 * np.sign(vbar), atol=1e-12)


#: Controller (43)'s gains, all distinct (Simulation 3 has λ1 = k5 = k6 = 10 and
#: Γ3 = Γ4 = 1, where a swap or a lost factor would not show).
C43_GAINS = {"k5": 7.0, "k6": 13.0, "lambda1": 11.0, "gamma1": 3.5, "gamma3": 1.7, "gamma4": 0.6, "alpha": 23.0}


def test_filtered_controller_equations():
    """Controller (43): the filters (40)-(41), the adaptation (44) and the
    modified reference (42) against the vector field, away from the singularity."""
    q = [[-0.785398, 0.785398], [0.0, 1.570796], [0.785398, -0.785398], [0.785398, 1.2]]
    sc = mrmjax.load_scenario("sim3", overrides={"initial": {"q": q}, "gains": C43_GAINS})
    k5, k6, lam, g1, g3, g4, alpha = (C43_GAINS[k] for k in ("k5", "k6", "lambda1", "gamma1", "gamma3", "gamma4", "alpha"))
    p, s0 = sc.params, sc.state0
    rng = np.random.default_rng(3)
    s = s0.replace(W=jnp.asarray(rng.normal(size=(4, 2, 2))), z=s0.z + 0.05, qd_mr=s0.qd_mr + 0.1)
    t = jnp.asarray(0.2)
    d, _ = mrmjax.evaluate(p, s, t)
    robot = p.robot
    x, _ = mrmjax.measure(p, s)
    lead = p.leader.derivatives(t, 1)
    e = mrmjax.consensus_error(p.graph, x, lead[0])
    jh = jax.vmap(robot.jacobian)(s.q, s.ahat_k)
    ehd = mrmjax.consensus_error(p.graph, jnp.einsum("nij,nj->ni", jh, s.qd), lead[1])
    for i in range(4):
        y = lam * (x[i] - s.z[i])
        np.testing.assert_allclose(d.z[i], y, atol=1e-12)
        np.testing.assert_allclose(d.W[i], lam * (robot.kinematic_regressor(s.q[i], s.qd[i]) - s.W[i]), atol=1e-12)
        np.testing.assert_allclose(d.ahat_k[i], -g3 * g4 * s.W[i].T @ (s.W[i] @ s.ahat_k[i] - y), atol=1e-12)
        _, djh = jax.jvp(robot.jacobian, (s.q[i], s.ahat_k[i]), (s.qd[i], d.ahat_k[i]))
        # (42) multiplied through by Ĵ: Ĵ (q̈_mr + k6 q̇_mr) = dv̂ + k6 v̂ − k5 ė̂ − dĴ q̇_mr − k5 k6 e
        lhs = jh[i] @ (d.qd_mr[i] + k6 * s.qd_mr[i])
        rhs = d.vhat[i] + k6 * s.vhat[i] - k5 * ehd[i] - djh @ s.qd_mr[i] - k5 * k6 * e[i]
        np.testing.assert_allclose(lhs, rhs, rtol=1e-10, atol=1e-10)
        r = s.qd[i] - s.qd_mr[i]
        yd = robot.dynamic_regressor(s.q[i], s.qd[i], s.qd_mr[i], d.qd_mr[i])
        np.testing.assert_allclose(d.ahat_d[i], -g1 * yd.T @ r, atol=1e-10)
        tau = yd @ s.ahat_d[i] - alpha * r
        qdd = np.linalg.solve(robot.inertia(s.q[i], p.a_d[i]), tau - robot.coriolis(s.q[i], s.qd[i], p.a_d[i]) @ s.qd[i])
        np.testing.assert_allclose(d.qd[i], qdd, rtol=1e-10, atol=1e-10)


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


#: The gains each law's equations contain (spec sections 3-5).
USED = {"sim2": ["k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"],
        "sim3": ["k1", "k2", "k3", "k5", "k6", "alpha", "gamma1", "gamma3", "gamma4", "lambda1"]}


@pytest.mark.parametrize("name", ["sim2", "sim3"])
def test_each_gain_reaches_only_its_laws(name):
    """No cross-wiring: the gradient of the whole field (every rate and τ,
    weighted at random) with respect to the gains is non-zero for each gain the
    controller's equations contain and exactly zero for every other, at a
    random state away from singularities and switching surfaces (the
    rollout-level gradients are checked against central differences in
    tests/test_tune.py)."""
    sc = mrmjax.load_scenario(name)
    rng = np.random.default_rng(7)
    state = jax.tree.map(lambda a: a + 0.1 * rng.standard_normal(a.shape), sc.state0)
    weights = jax.tree.map(lambda a: rng.standard_normal(a.shape), state)
    w_tau = rng.standard_normal(state.q.shape)

    def probe(gains):
        d, aux = mrmjax.evaluate(sc.params.replace(gains=gains), state, jnp.asarray(0.3))
        return sum(jnp.vdot(w, a) for w, a in zip(jax.tree.leaves(weights), jax.tree.leaves(d))) + jnp.vdot(w_tau, aux.tau)

    grads = jax.grad(probe)(sc.params.gains)
    assert float(jnp.min(jnp.abs(mrmjax.evaluate(sc.params, state, jnp.asarray(0.3))[1].w))) > 1e-2
    assert sorted(grads) == sorted(USED[name])  # the law's gains are the ones it uses, each reaching the field
    for k in grads:
        g = float(getattr(grads, k))
        assert np.isfinite(g) and g != 0.0, (k, g)
