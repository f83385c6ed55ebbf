"""The law protocol (spec section 12): a law written here, outside mrmjax/,
with no edit to the library, runs in continuous time, sampled with delay and
loss, batched as sweeps run it, and under the tuner's gradient; and the
protocol's own checks (gains, composition)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import mrmjax
from mrmjax import laws


@dataclasses.dataclass(frozen=True)
class PConsensus(laws.Law):
    """Proportional task-space consensus without adaptation: each arm pulls its
    end effector towards its neighbours' (and, with leader access, the
    leader's) through its fixed kinematic estimate,
    ``τ_i = −kp Ĵ_iᵀ Σ_j a_ij (X_i − X_j) + b_i (X_i − X0)) − kd q̇_i``."""

    name = "p_consensus"
    label = "P consensus"
    gain_names = ("kp", "kd")
    messages = {"X": 0}
    initial = ("ahat_k",)
    records = ("ahat_k",)

    def init(self, model, gains, given, inputs, shared):
        return {"ahat_k": given["ahat_k"]}

    def message_values(self, model, gains, inputs, state):
        return {"X": inputs.x}

    def rates(self, model, gains, inputs, state, shared):
        jhat = model.jacobian(inputs.q, state["ahat_k"])
        tau = -gains.kp * laws.tmatvec(jhat, inputs.sums["X"]) - gains.kd * inputs.qd
        return laws.Out(rates={"ahat_k": jnp.zeros_like(state["ahat_k"])}, tau=tau)


KP, KD = 7.0, 3.0  # distinct, so a swap shows
AHAT_K = np.array([1.1, 0.9])


def _team(**over):
    sc = mrmjax.load_scenario("sim2", overrides=over or None)
    law = PConsensus()
    p = sc.params.replace(law=law, gains=law.gains({"kp": KP, "kd": KD}))
    s0 = mrmjax.initial_state(p, sc.state0.q, sc.state0.qd, ahat_k=np.tile(AHAT_K, (4, 1)))
    return sc, p, s0


def _tau_by_hand(p, q, qd, t):
    """The law's torque from its formula, in NumPy (the planar arm's Ĵ, spec section 2)."""
    a, b = np.asarray(p.graph.adjacency), np.asarray(p.graph.leader_access)
    l1, l2 = np.asarray(p.a_k).T
    x = np.stack([l1 * np.cos(q[:, 0]) + l2 * np.cos(q[:, 0] + q[:, 1]),
                  l1 * np.sin(q[:, 0]) + l2 * np.sin(q[:, 0] + q[:, 1])], -1) + np.asarray(p.base)
    x0 = np.asarray(p.leader.derivatives(t, 0)[0])
    e = a.sum(1)[:, None] * x - a @ x + b[:, None] * (x - x0)
    h1, h2 = AHAT_K
    s1, c1, s12, c12 = np.sin(q[:, 0]), np.cos(q[:, 0]), np.sin(q.sum(1)), np.cos(q.sum(1))
    jhat = np.stack([np.stack([-h1 * s1 - h2 * s12, -h2 * s12], -1), np.stack([h1 * c1 + h2 * c12, h2 * c12], -1)], 1)
    return -KP * np.einsum("nij,ni->nj", jhat, e) - KD * qd


def test_a_law_of_ones_own_runs_in_continuous_time():
    sc, p, s0 = _team()
    assert mrmjax.implementation(p) is None  # not the paper's (29): the generic pipeline
    rng = np.random.default_rng(3)
    q, qd = rng.uniform(-1, 1, (4, 2)), rng.uniform(-1, 1, (4, 2))
    d, aux = mrmjax.evaluate(p, s0.replace(q=jnp.asarray(q), qd=jnp.asarray(qd)), jnp.asarray(0.7))
    np.testing.assert_allclose(np.asarray(aux.tau), _tau_by_hand(p, q, qd, 0.7), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(d.q), qd)  # the plant integrates
    sol = mrmjax.simulate(p, s0, 0.2, save_every=0.05, integrator=mrmjax.RK4(dt=1e-3))
    assert not bool(sol.health.nonfinite)
    assert set(sol.ys) >= {"X", "tau", "ahat_k"} and "vhat" not in sol.ys  # the law's records, not the paper's
    np.testing.assert_allclose(np.asarray(sol.ys["tau"][0]), _tau_by_hand(p, np.asarray(s0.q), np.asarray(s0.qd), 0.0),
                               rtol=1e-12, atol=1e-12)


def test_a_law_of_ones_own_runs_sampled_with_delay_and_loss():
    imp = {"implementation": {"control_period": 1e-3, "substeps": 2, "delay": 1, "loss": 0.2, "seed": 5},
           "horizon": 0.05, "save_every": 0.01}
    sc, p, s0 = _team(**imp)
    sc_smp = p.sampling
    p = p.replace(sampling=mrmjax.sampling(4, p.law, 1e-3, substeps=2, delay=1, loss=0.2, seed=5))
    assert p.sampling.buffer == sc_smp.buffer == 2
    sol = mrmjax.simulate(p, s0, 0.05, save_every=0.01)
    assert not bool(sol.health.nonfinite)
    # At t = 0 every message held is the start's: the torque is the law's at the start.
    np.testing.assert_allclose(np.asarray(sol.ys["tau"][0]), _tau_by_hand(p, np.asarray(s0.q), np.asarray(s0.qd), 0.0),
                               rtol=1e-12, atol=1e-12)
    lossless = mrmjax.simulate(p.replace(sampling=p.sampling.replace(loss=None)), s0, 0.05, save_every=0.01)
    assert float(jnp.max(jnp.abs(lossless.ys["tau"][1:] - sol.ys["tau"][1:]))) > 0  # the losses change what is heard


def test_a_law_of_ones_own_runs_batched_like_one_rollout_per_member():
    sc, p, s0 = _team()
    rng = np.random.default_rng(11)
    qs = jnp.asarray(np.asarray(s0.q)[None] + 0.1 * rng.standard_normal((3, 4, 2)))
    states = jax.vmap(lambda q: s0.replace(q=q))(qs)
    kw = dict(save_every=0.05, integrator=mrmjax.RK4(dt=1e-3))
    batch = jax.jit(lambda s: mrmjax.rollout_batch(p, s, 0.1, **kw))(states)
    one = jax.jit(jax.vmap(lambda s: mrmjax.rollout(p, s, 0.1, **kw)))(states)
    np.testing.assert_allclose(np.asarray(batch.ys["X"]), np.asarray(one.ys["X"]), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(np.asarray(batch.final.q), np.asarray(one.final.q), rtol=1e-11, atol=1e-12)


def test_a_law_of_ones_own_is_tuned_on_one_gain():
    sc, p, s0 = _team()
    integ = mrmjax.RK4(dt=2e-3, checkpoint=True)

    def loss(log_kp):
        pp = p.replace(gains=p.gains.replace(kp=jnp.exp(log_kp)))
        sol = mrmjax.rollout(pp, s0, 0.2, save_every=0.05, integrator=integ)
        return jnp.mean(jnp.sum((sol.ys["X"] - sol.ys["X0"][:, None]) ** 2, -1))

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    x = jnp.log(jnp.asarray(KP))
    f0, g = value_and_grad(x)
    h = 1e-4
    fd = (value_and_grad(x + h)[0] - value_and_grad(x - h)[0]) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5) and float(g) != 0.0
    opt = optax.adam(0.1)
    upd, _ = opt.update(g, opt.init(x))
    assert float(value_and_grad(optax.apply_updates(x, upd))[0]) < float(f0)  # one Adam step lowers the loss


def test_gains_are_the_laws_own():
    law = PConsensus()
    with pytest.raises(laws.LawError, match=r"unknown key 'gains.kq': p_consensus has no gain 'kq'; its gains are kp, kd"):
        law.gains({"kp": 1.0, "kq": 2.0})
    with pytest.raises(laws.LawError, match=r"gains.kd is missing.*kp, kd"):
        law.gains({"kp": 1.0})
    with pytest.raises(mrmjax.ScenarioError, match=r"c43 has no gain 'k4'; its gains are k1, k2, k3, k5, k6"):
        mrmjax.load_scenario("sim3", overrides={"gains": {"k4": 1.0}})
    g = mrmjax.load_scenario("sim3").params.gains
    assert sorted(g) == sorted(("k1", "k2", "k3", "k5", "k6", "alpha", "gamma1", "gamma3", "gamma4", "lambda1"))


def test_composition_checks_what_the_controller_needs():
    with pytest.raises(laws.LawError, match="needs the estimator output 'v'"):
        laws.Composite(PConsensus.__new__(type("Silent", (laws.Law,), {"drives": False})), laws.MeasuredVelocity())
    with pytest.raises(laws.LawError, match="commands a torque"):
        laws.Composite(PConsensus(), laws.MeasuredVelocity())


# -- the paper's laws through the protocol against the field as written before it ------------------------
LEGACY_CASES = [("sim1a", {}), ("sim2", {}), ("sim3", {}), ("spatial3", {}), ("spatial3", {"controller": "c43"}),
                ("mixed3", {}), ("mixed3", {"controller": "c43"})]


@pytest.mark.parametrize("name, over", LEGACY_CASES, ids=[n + ("-c43" if o else "") for n, o in LEGACY_CASES])
@pytest.mark.parametrize("sampled", [False, True], ids=["continuous", "sampled"])
def test_paper_laws_equal_the_field_written_before_the_protocol(name, over, sampled):
    """Every rate and τ of the protocol's pipeline (messages, the network's
    sums, each law's rates) equal the hand-wired field of
    tests/_legacy_field.py to 1e-13, at a random state and time, for the planar
    arm, a serial arm and a mixed team; sampled: with random sensed X, Ẋ,
    received sums and a delayed leader. Eager (each program is used once)."""
    from _legacy_field import _Fields, rates_minor
    from mrmjax.network._minor import to_minor
    from mrmjax.network._system import Readings, network_rates

    sc = mrmjax.load_scenario(name, overrides=over or None)
    p = sc.params.replace(implementation="generic")
    rng = np.random.default_rng(17)
    s = sc.state0.replace(**{k: v + 0.1 * rng.standard_normal(v.shape) for k, v in sc.state0.fields.items()})
    t = jnp.asarray(0.37)
    readings = None
    if sampled:
        n, n_x = s.vhat.shape
        r = lambda: jnp.asarray(rng.standard_normal((n, n_x)))
        readings = Readings(x=r(), xdot=r(), heard={m: r() for m in p.law.messages}, leader=(r(), r()))
    with jax.disable_jit():
        new, new_aux = network_rates(p, to_minor(s, False), t, None, readings)
        fields = {"ahat_k": p.a_k, **s.fields}  # the old observer-only field read Ĵ's w at an ahat_k
        old, (old_tau, old_w) = rates_minor(p, _Fields(**to_minor(fields, False)), t, None, readings)
    assert set(new.fields) <= set(vars(old))
    for k, v in new.fields.items():
        ref = np.asarray(getattr(old, k))
        np.testing.assert_allclose(v, ref, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(ref).max()), err_msg=k)
    np.testing.assert_allclose(new_aux.tau, old_tau, rtol=1e-13, atol=1e-13 * max(1.0, np.abs(old_tau).max()))
    if p.law.drives:
        np.testing.assert_allclose(new_aux.w, old_w, rtol=1e-13)


def test_gains_copy_and_pickle_and_sign_eps_of_any_law():
    import copy
    import pickle

    sc = mrmjax.load_scenario("sim2")
    g = sc.params.gains
    for twin in (copy.copy(g), copy.deepcopy(g), pickle.loads(pickle.dumps(g))):
        assert list(twin) == list(g) and all(float(twin[k]) == float(g[k]) for k in g)
    assert float(copy.deepcopy(sc.params).gains.k4) == 5.0
    smooth = sc.params.replace(sign_eps=0.05)
    assert smooth.sign_eps == 0.05 and smooth.law.controller == sc.params.law.controller
    own = sc.params.replace(law=laws.Composite(laws.DistributedObserver(), laws.FilteredVelocity()))  # no alias
    assert own.replace(sign_eps=0.2).law.estimator.sign_eps == 0.2
    with pytest.raises(laws.LawError, match="p_consensus has no sign_eps"):
        sc.params.replace(law=PConsensus()).replace(sign_eps=0.1)
