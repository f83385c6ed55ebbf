"""The closed-form hot path of controller (29) against the generic pipeline:
the vector field, what it reports, its gradients, and whole rollouts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.laws import _c29_planar as closed_form
from mrmjax.network._system import evaluate_generic

LEAVES = ("q", "qd", "vhat", "xi", "ahat_d", "ahat_k")  # the observer (8)'s and (29)'s state, the plant's


def _shaken(sc, scale=0.3, seed=0):
    """The scenario's initial state with every integrated leaf perturbed."""
    rng = np.random.default_rng(seed)
    s = sc.state0
    return s.replace(**{k: getattr(s, k) + scale * rng.standard_normal(getattr(s, k).shape)
                        for k in ("q", "qd", "vhat", "xi", "ahat_d", "ahat_k")})


def _assert_same_field(p, s, t, rtol=1e-12):
    assert (mrmjax.implementation(p) is not None)
    d1, a1 = jax.jit(mrmjax.evaluate)(p, s, jnp.asarray(t))
    d2, a2 = jax.jit(evaluate_generic)(p, s, jnp.asarray(t))
    assert set(d1.fields) == set(d2.fields) == set(LEAVES)
    for k in LEAVES:
        ref = np.asarray(getattr(d2, k))
        np.testing.assert_allclose(getattr(d1, k), ref, rtol=rtol, atol=rtol * max(1.0, np.abs(ref).max()), err_msg=k)
    np.testing.assert_allclose(a1.tau, a2.tau, rtol=rtol, atol=rtol * max(1.0, float(np.abs(a2.tau).max())))
    np.testing.assert_allclose(a1.w, a2.w, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("overrides", [
    {},
    {"robot": {"gravity": True}, "initial": {"ahat_d": [1.0, 0.5, 0.5, 10.0, 5.0]}},
    {"observer": {"sign_eps": 0.05}},
    {"singularity": {"w0": 5.0, "mu0": 0.5}},  # every agent inside the damped zone
    {"robot": {"l1": [1.0, 0.9, 1.1, 1.0], "m2": [1.0, 1.3, 0.8, 1.0], "base": [0.1, -0.2]}},
], ids=["paper", "gravity", "smooth-sign", "damped", "heterogeneous"])
def test_field_equals_the_generic_pipeline(overrides):
    sc = mrmjax.load_scenario("sim2", overrides=overrides)
    for seed, t in ((0, 0.0), (1, 0.7), (2, 13.1)):
        _assert_same_field(sc.params, _shaken(sc, seed=seed), t)
    if "singularity" in overrides:
        w = jax.jit(mrmjax.evaluate)(sc.params, _shaken(sc), jnp.asarray(0.0))[1].w
        assert np.all(np.asarray(w) < 5.0)


def test_held_signs_equal_the_generic_pipeline(sim2):
    """The observer's ``sgn`` held at given values (what a located step
    passes, NaN: not held) goes through both fields alike."""
    s = _shaken(sim2)
    rng = np.random.default_rng(5)
    signs = rng.choice([-1.0, 0.0, 1.0, np.nan], size=s.vhat.shape)
    d1, a1 = jax.jit(mrmjax.evaluate)(sim2.params, s, jnp.asarray(0.4), signs)
    d2, a2 = jax.jit(evaluate_generic)(sim2.params, s, jnp.asarray(0.4), signs)
    free = jax.jit(mrmjax.evaluate)(sim2.params, s, jnp.asarray(0.4))[0]
    assert np.max(np.abs(np.asarray(d1.xi) - np.asarray(free.xi))) > 1e-3  # the held signs act
    for k in LEAVES:
        ref = np.asarray(getattr(d2, k))
        np.testing.assert_allclose(getattr(d1, k), ref, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(ref).max()), err_msg=k)
    np.testing.assert_allclose(a1.tau, a2.tau, rtol=1e-12, atol=1e-12 * float(np.abs(a2.tau).max()))


def test_field_equals_the_generic_pipeline_at_the_singular_start(sim2):
    """Table 1's agent 4 starts on the singularity (q2 = 0): w = 0, damped."""
    _assert_same_field(sim2.params, sim2.state0, 0.0, rtol=1e-11)


def test_field_with_a_general_leader():
    sc = mrmjax.load_scenario("sim2")
    lead = mrmjax.LeaderFunction(lambda t: jnp.stack([1 + 0.5 * jnp.cos(t) + 0.1 * t, 1 + 0.3 * jnp.sin(2 * t)]))
    _assert_same_field(sc.params.replace(leader=lead), _shaken(sc), 1.3)


def test_other_configurations_take_the_generic_path(sim3):
    assert mrmjax.implementation(sim3.params) is None
    assert mrmjax.implementation(sim3.params.replace(controller="observer")) is None


def test_gradients_equal_the_generic_pipeline(sim2):
    """Reverse mode through the closed form (product and quotient rules
    written out) against reverse mode through the generic one (jvp inside):
    every gain, the state, and the damping parameters."""
    p, s = sim2.params, _shaken(sim2)
    weights = jax.tree.map(lambda a: jnp.asarray(np.random.default_rng(3).standard_normal(a.shape)), s)

    def scalar(field):
        def f(gains, state, w0, mu0):
            d, aux = field(p.replace(gains=gains, w0=w0, mu0=mu0), state, jnp.asarray(0.4))
            return sum(jnp.sum(a * b) for a, b in zip(jax.tree.leaves(d), jax.tree.leaves(weights))) + 1e-3 * jnp.sum(aux.tau)
        return jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))

    args = (p.gains, s, p.w0 * 3.0, p.mu0)  # w0 raised so the damping terms take part
    g1, g2 = scalar(mrmjax.evaluate)(*args), scalar(evaluate_generic)(*args)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, float(np.abs(b).max())))


def test_unpack_pack_round_trip(sim2):
    s = _shaken(sim2)
    y = closed_form.unpack(s)
    assert all(v.shape == (4,) for v in y.values())
    back = closed_form.pack(y, s)
    for k in LEAVES:
        np.testing.assert_array_equal(getattr(back, k), getattr(s, k))


def test_fusion_barrier_is_the_identity_and_propagates_nan():
    xs = (jnp.arange(3.0), jnp.ones((2, 2)))
    out = closed_form.fusion_barrier(jnp.asarray(1.0), xs)
    for a, b in zip(out, xs):
        np.testing.assert_array_equal(a, b)
    assert np.all(np.isnan(closed_form.fusion_barrier(jnp.asarray(jnp.nan), xs)[0]))
    g = jax.grad(lambda x: jnp.sum(closed_form.fusion_barrier(jnp.asarray(0.0), (x * x,))[0]))(jnp.arange(3.0))
    np.testing.assert_array_equal(g, 2 * jnp.arange(3.0))


def _assert_trees_close(a_tree, b_tree, rtol=1e-10):
    for a, b in zip(jax.tree.leaves(a_tree), jax.tree.leaves(b_tree)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape
        if a.dtype == bool or np.issubdtype(a.dtype, np.integer):
            np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * max(1.0, float(np.nanmax(np.abs(b)))))


def _near(sc, seed):
    """The scenario's initial state with q, q̇, v̂ moved by ~0.01 (a stable start)."""
    rng = np.random.default_rng(seed)
    s = sc.state0
    return s.replace(**{k: getattr(s, k) + 0.01 * rng.standard_normal(getattr(s, k).shape) for k in ("q", "qd", "vhat")})


def _batch(sc, batch=3):
    return jax.tree.map(lambda *a: jnp.stack(a), *[_near(sc, k) for k in range(batch)])


#: The stiff start (spec section 7) needs small steps: 0.02 s at 2.5e-5 s (c29), 1e-2 s at 6.25e-6 s (c43).
STIFF = {"sim2": (0.02, 2.5e-5), "sim3": (0.01, 6.25e-6)}


@pytest.mark.parametrize("implementation", ["auto", "jax_vjp"])
def test_rollout_batch_equals_the_generic_rollout(implementation):
    """Every registered implementation of (8)+(29) on the planar arm against
    the generic pipeline (``Params.implementation``): the hot path's
    batch-minor RK4 rollout (columns, (N, B)), with its hand-written adjoint
    or JAX's, against the generic pipeline's batch (component-major (…, N,
    B), the params shared by the members): two derivations of the same
    field, the same trajectories, saved samples and health, through the
    singular start."""
    sc = mrmjax.load_scenario("sim2")
    states = _batch(sc)
    horizon, dt = STIFF["sim2"]
    kw = dict(save_every=horizon / 2, integrator=mrmjax.RK4(dt=dt))
    fast, generic = (sc.params.replace(implementation=i) for i in (implementation, "generic"))
    assert isinstance(mrmjax.system_for(fast).batched(False), closed_form.ColumnField)
    assert mrmjax.implementation(generic) is None and isinstance(mrmjax.system_for(generic).batched(False),
                                                                 mrmjax.network._system.MinorField)
    run = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, horizon, **kw))
    got, ref = run(fast, states), run(generic, states)
    assert not np.any(np.asarray(ref.health.nonfinite)) and float(jnp.max(ref.health.peak_torque)) < 1e6
    assert np.all(np.asarray(got.health.damping_active)[:, 3])  # agent 4 starts singular
    _assert_trees_close(got, ref, rtol=1e-9)


def test_rollout_batch_of_c43_equals_one_rollout_per_member():
    """Controller (43) takes the generic pipeline's batch layout (every leaf
    (…, N, B), mrmjax.network._minor): each member of a batch, with its own gains,
    graph and leader, against its own un-batched rollout (one team,
    component-major (…, N))."""
    base = mrmjax.load_scenario("sim3")
    scs = [base, mrmjax.load_scenario("sim3", overrides={
        "gains": {"k5": 6.5, "k6": 1.7, "lambda1": 40.0}, "leader": {"radius": 0.4, "phase": 0.3},
        "graph": {"n_agents": 4, "edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leader_access": [2, 4]}})]
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params for s in scs])
    states = jax.tree.map(lambda *a: jnp.stack(a), *[jax.tree.map(lambda a: a[k], _batch(s, 2)) for k, s in enumerate(scs)])
    horizon, dt = STIFF["sim3"]
    kw = dict(save_every=horizon / 2, integrator=mrmjax.RK4(dt=dt))
    got = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, horizon, batch_params=True, **kw))(params, states)
    one = jax.jit(lambda p, s: mrmjax.rollout(p, s, horizon, **kw))
    for k in range(2):
        ref = one(scs[k].params, jax.tree.map(lambda a: a[k], states))
        assert not bool(ref.health.nonfinite)
        _assert_trees_close(jax.tree.map(lambda a: a[k], got), ref)
    assert float(jnp.max(jnp.abs(got.final.q[0] - got.final.q[1]))) > 1e-3


def test_rollout_batch_equals_vmap_of_rollout_batched_params():
    """Every member its own graph, gains, bodies and leader."""
    scs = [mrmjax.load_scenario("sim2", overrides=o) for o in (
        {}, {"graph": {"n_agents": 4, "edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leader_access": [2, 4]}},
        {"gains": {"k4": 7.0, "alpha": 30.0}, "robot": {"l1": [1.0, 0.9, 1.1, 1.0]},
         "leader": {"radius": 0.4, "phase": 0.3}, "singularity": {"w0": 0.6}})]
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params for s in scs])
    states = jax.tree.map(lambda *a: jnp.stack(a), *[_near(s, k) for k, s in enumerate(scs)])
    kw = dict(save_every=0.01, integrator=mrmjax.RK4(dt=2.5e-5))
    got = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, 0.02, batch_params=True, **kw))(params, states)
    ref = jax.jit(jax.vmap(lambda p, s: mrmjax.rollout(p, s, 0.02, **kw)))(params, states)
    assert not np.any(np.asarray(ref.health.nonfinite))
    _assert_trees_close(got, ref)


def test_rollout_batch_batched_params_gravity_smooth_sign_general_leader():
    """The other branches of the batched closed form: gravity, tanh sign, a
    leader without array leaves, and one member's NaN flagged for it alone."""
    lead = mrmjax.LeaderFunction(lambda t: jnp.stack([1 + 0.5 * jnp.cos(t), 1 + 0.5 * jnp.sin(t)]))
    over = {"robot": {"gravity": True}, "initial": {"ahat_d": [4.0, 0.5, 0.5, 10.0, 5.0]}, "observer": {"sign_eps": 0.05}}
    scs = [mrmjax.load_scenario("sim2", overrides=dict(over, gains={"k4": k4})) for k4 in (5.0, 8.0, 3.0)]
    params = jax.tree.map(lambda *a: jnp.stack(a), *[s.params.replace(leader=lead) for s in scs])
    states = jax.tree.map(lambda *a: jnp.stack(a), *[_near(s, k) for k, s in enumerate(scs)])
    states = states.replace(q=states.q.at[1, 2, 0].set(jnp.nan))
    kw = dict(save_every=0.01, integrator=mrmjax.RK4(dt=2.5e-5))
    got = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, 0.02, batch_params=True, **kw))(params, states)
    ref = jax.jit(jax.vmap(lambda p, s: mrmjax.rollout(p, s, 0.02, **kw)))(params, states)
    np.testing.assert_array_equal(got.health.nonfinite, [False, True, False])
    np.testing.assert_array_equal(ref.health.nonfinite, [False, True, False])
    keep = lambda tree: jax.tree.map(lambda a: a[np.array([0, 2])], tree)
    _assert_trees_close(keep(got), keep(ref))
