"""Rollouts: jit vs eager, vmap vs loop, one compile for two graphs, gradients
with respect to every gain, float32 against float64."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax

FIXED = mrmjax.RK4(dt=2e-5)


def _short(sc, horizon=0.002, save_every=0.001, integrator=FIXED, fn=mrmjax.simulate):
    return fn(sc.params, sc.state0, horizon, save_every=save_every, integrator=integrator)


def test_jit_matches_eager(sim2):
    jitted = _short(sim2, horizon=0.0002, save_every=0.0001)
    with jax.disable_jit():
        eager = _short(sim2, horizon=0.0002, save_every=0.0001, fn=mrmjax.rollout)
    np.testing.assert_allclose(jitted.ys["X"], eager.ys["X"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(jitted.final.ahat_d, eager.final.ahat_d, rtol=1e-12, atol=1e-12)


def test_vmap_matches_loop(sim2):
    p, s0 = sim2.params, sim2.state0
    q0 = jnp.stack([s0.q + 0.01 * k for k in range(3)])
    states = jax.vmap(lambda q: mrmjax.initial_state(p, q, s0.qd, s0.vhat, s0.ahat_k, s0.ahat_d))(q0)
    # Each member alone: mrmjax.simulate over test_jit_matches_eager's horizon (its program).
    run = lambda s: mrmjax.rollout(p, s, 0.0002, save_every=0.0001, integrator=FIXED)
    batched = jax.jit(jax.vmap(run))(states)
    for k in range(3):
        single = _short(types.SimpleNamespace(params=p, state0=jax.tree.map(lambda a: a[k], states)), horizon=0.0002,
                        save_every=0.0001)
        np.testing.assert_allclose(batched.ys["X"][k], single.ys["X"], rtol=1e-12, atol=1e-13)
        assert bool(batched.health.nonfinite[k]) == bool(single.health.nonfinite)


def test_one_compile_serves_two_graphs(sim2):
    """Graphs and gains are array leaves: a ring and a complete graph of 4 share
    one compiled program of the public ``simulate``."""
    a = sim2.params
    b = a.replace(graph=mrmjax.Graph(jnp.asarray(mrmjax.complete(4)), jnp.asarray([1.0, 0.0, 0.0, 0.0])),
                  gains=a.gains.replace(k4=jnp.asarray(7.0)))
    run = lambda p: mrmjax.simulate(p, sim2.state0, 0.001, save_every=0.001, integrator=mrmjax.RK4(dt=1.25e-4))
    before = mrmjax.simulate._cache_size()
    qa = run(a).final.q
    assert mrmjax.simulate._cache_size() == before + 1
    qb = run(b).final.q
    assert mrmjax.simulate._cache_size() == before + 1
    assert not np.allclose(qa, qb)


def test_grad_every_gain_c29():
    """jax.grad of a tracking cost through one checkpointed rollout of
    controller (29): finite for every gain, non-zero for each gain the
    controller uses and exactly zero for the others (smoothed sign); α and k4
    against central differences of the same cost. Controller (43)'s batch
    gradient is vmap of this rollout's, checked gain by gain against central
    differences in tests/test_tune.py; cross-wiring of both laws, field by
    field, in tests/test_controller.py."""
    sc = mrmjax.load_scenario("sim2", overrides={"observer": {"sign_eps": 0.05}})

    def cost(gains):
        p = sc.params.replace(gains=gains)
        sol = mrmjax.rollout(p, sc.state0, 0.002, save_every=0.001, integrator=mrmjax.RK4(dt=2e-5, checkpoint=True))
        return jnp.mean(jnp.sum((sol.ys["X"] - sol.ys["X0"][:, None]) ** 2, -1)) + 1e-8 * jnp.mean(sol.ys["tau"] ** 2)

    g0 = sc.params.gains
    # One program (the value and the gradient) for the gradient and the central differences.
    value_and_grad = jax.jit(jax.value_and_grad(cost))
    grads = value_and_grad(g0)[1]
    used = ["k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"]
    assert sorted(g0) == sorted(used)  # the law's gains are the ones it uses, each reaching the cost
    for k in g0:
        assert np.isfinite(float(getattr(grads, k))) and float(getattr(grads, k)) != 0.0, (k, float(getattr(grads, k)))
    f = lambda g: value_and_grad(g)[0]
    for k in ("alpha", "k4"):
        d = 1e-4 * float(getattr(g0, k))
        fd = (f(g0.replace(**{k: getattr(g0, k) + d})) - f(g0.replace(**{k: getattr(g0, k) - d}))) / (2 * d)
        assert float(getattr(grads, k)) == pytest.approx(float(fd), rel=1e-5), k


def test_float32_runs_and_is_close_to_float64():
    sc64 = mrmjax.load_scenario("sim2")
    sc32 = mrmjax.load_scenario("sim2", dtype=jnp.float32)
    a = _short(sc64, horizon=0.05, save_every=0.01)
    b = _short(sc32, horizon=0.05, save_every=0.01)
    assert b.ys["X"].dtype == jnp.float32 and not bool(b.health.nonfinite)
    assert np.abs(np.asarray(a.ys["X"]) - np.asarray(b.ys["X"], np.float64)).max() < 1e-3
