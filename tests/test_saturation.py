"""Torque saturation (spec section 10): the plant receives clip(τ, −τ_max, τ_max),
the laws keep their commanded τ, and health reports the saturated fraction."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax._scenario import ScenarioError
from mrmjax.network._system import evaluate_generic

GENTLE = "tests/data/gentle_sim2.toml"
#: Per agent and joint, all distinct, each exceeded at some time and not at others on GENTLE.
LIMITS = [[35.0, 50.0], [25.0, 40.0], [60.0, 51.0], [50.0, 30.0]]


def _plant_qdd(robot, q, qd, tau, a_d):
    """q̈ = M⁻¹ (τ − C q̇ − G) per agent, in NumPy from the robot's M, C, G."""
    out = []
    for i in range(q.shape[0]):
        m = np.asarray(robot.inertia(q[i], a_d[i]))
        rhs = tau[i] - np.asarray(robot.coriolis(q[i], qd[i], a_d[i])) @ qd[i] - np.asarray(robot.gravity_torque(q[i], a_d[i]))
        out.append(np.linalg.solve(m, rhs))
    return np.array(out)


@pytest.mark.parametrize("name, field", [("sim2", mrmjax.evaluate), ("sim2", evaluate_generic), ("sim3", mrmjax.evaluate)],
                         ids=["c29-closed-form", "c29-generic", "c43"])
def test_plant_receives_the_clipped_torque(name, field):
    """At Simulation 2/3's start (|τ| up to 1e4) with limits that bind some
    joints of agents 1-3 and none of agent 4: the field's q̈ is the plant
    driven by clip(τ), its reported τ and every other rate are those of
    infinite limits; on the hot path infinite limits are no limits, bit for bit."""
    sc = mrmjax.load_scenario(name)
    p, s, t = sc.params, sc.state0, jnp.asarray(0.3)
    run = jax.jit(field)
    d0, a0 = run(p.replace(tau_max=jnp.full_like(p.a_k, jnp.inf)), s, t)
    tau = np.asarray(a0.tau)
    lim = np.abs(tau) * np.array([[0.5, 2.0], [2.0, 0.3], [0.9, 0.8], [3.0, 1.1]])
    d1, a1 = run(p.replace(tau_max=jnp.asarray(lim)), s, t)
    np.testing.assert_array_equal(a1.tau, tau)
    expected = _plant_qdd(p.robot, np.asarray(s.q), np.asarray(s.qd), np.clip(tau, -lim, lim), np.asarray(p.a_d))
    np.testing.assert_allclose(d1.qd, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    moved = np.abs(np.asarray(d1.qd) - np.asarray(d0.qd)).max(-1)
    assert np.all(moved[:3] > 1e-3 * np.abs(expected).max()) and moved[3] == 0
    law_fields = set(d1.fields) - {"q", "qd"}  # the law's own rates: (29)'s, or (43)'s with its filters
    assert law_fields >= {"vhat", "xi", "ahat_d", "ahat_k"} and ({"z", "W", "qd_mr"} <= law_fields) == (name == "sim3")
    for k in law_fields:
        np.testing.assert_array_equal(getattr(d1, k), getattr(d0, k), err_msg=k)
    if field is mrmjax.evaluate and name == "sim2":
        for x, y in zip(jax.tree.leaves(run(p, s, t)), jax.tree.leaves((d0, a0))):
            np.testing.assert_array_equal(x, y)


def test_rollout_saturated_fraction_and_applied_torque():
    """RK4 with one step per save interval: the applied torque never exceeds
    the limit and is clip(τ); the reported fraction is the count of saved
    samples (before the last) where some joint's |τ| > τ_max."""
    sc = mrmjax.load_scenario(GENTLE, overrides={"implementation": {"tau_max": LIMITS}})
    sol = jax.jit(lambda p, s: mrmjax.rollout(p, s, 0.1, save_every=1e-3, integrator=mrmjax.RK4(dt=1e-3)))(
        sc.params, sc.state0)
    tau, applied, lim = np.asarray(sol.ys["tau"]), np.asarray(sol.ys["tau_applied"]), np.asarray(LIMITS)
    assert not bool(sol.health.nonfinite)
    assert np.all(np.abs(applied) <= lim)
    np.testing.assert_array_equal(applied, np.clip(tau, -lim, lim))
    count = (np.abs(tau[:-1]) > lim).any(-1).mean(0)
    assert np.all((count > 0) & (count < 1)) and len(set(count.tolist())) > 2, count
    np.testing.assert_allclose(sol.health.saturated, count, rtol=1e-12)


@pytest.mark.parametrize("value, match", [(0.0, "> 0"), ([1.0, 2.0, 3.0], r"shape \(4, 2\)"), ("big", "numbers")])
def test_bad_limits_rejected(value, match):
    with pytest.raises(ScenarioError, match=rf"implementation.tau_max.*{match}"):
        mrmjax.load_scenario("sim2", overrides={"implementation": {"tau_max": value}})


def test_limits_broadcast():
    sc = mrmjax.load_scenario("sim2", overrides={"implementation": {"tau_max": [30.0, 20.0]}})
    np.testing.assert_array_equal(sc.params.tau_max, np.tile([30.0, 20.0], (4, 1)))
    assert mrmjax.load_scenario("sim2").params.tau_max is None
