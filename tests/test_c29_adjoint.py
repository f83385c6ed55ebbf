"""The hand-written VJP of controller (29)'s closed form
(:mod:`mrmjax._c29_adjoint`) against ``jax.vjp`` of the same function under
JAX's own derivative: the element-wise law on random columns in every
configuration it takes, and the whole field on a batch of Simulation 2 teams."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mrmjax.laws import _c29_planar_adjoint as adjoint
from mrmjax.laws import _c29_planar as closed_form

N, B = 4, 3


def _max_rel_diff(a_tree, b_tree):
    """The largest ``max|a − b| / max|b|`` over the leaves (0 for an all-zero ``b`` equal to ``a``)."""
    out = 0.0
    for a, b in zip(jax.tree.leaves(a_tree), jax.tree.leaves(b_tree), strict=True):
        scale = float(jnp.max(jnp.abs(b)))
        diff = float(jnp.max(jnp.abs(a - b)))
        out = max(out, diff / scale if scale > 0 else diff)
    return out


def _random_law_inputs(rng, gravity, limits, per_team_gains):
    x = {k: jnp.asarray(rng.standard_normal((N, B))) for k in adjoint.COLUMNS}
    x["ak1"], x["ak2"] = x["ak1"] + 1.5, x["ak2"] + 1.2
    shape = (B,) if per_team_gains else ()
    for i, k in enumerate(adjoint.SHARED):  # distinct gains, so a swap shows
        x[k] = jnp.asarray(0.5 + 0.37 * i + 0.1 * rng.random(shape))
    x["w0"] = jnp.asarray(0.8 + 0.05 * rng.random(shape))  # some members inside the damped zone, some outside
    n_d = 5 if gravity else 3
    ad = tuple(jnp.asarray(rng.standard_normal((N, B))) for _ in range(n_d))
    th = tuple(jnp.asarray(1.0 + 0.3 * i + 0.1 * rng.random((N, 1))) for i in range(n_d))
    lim = (jnp.asarray(0.5 + rng.random((N, 1))), jnp.asarray(0.5 + rng.random((N, 1)))) if limits else None
    return x, ad, th, lim, jnp.asarray(0.3)


@pytest.mark.parametrize("gravity, limits, per_team_gains", [(True, True, True)])  # the field test: none of them
def test_hand_vjp_equals_jax_vjp(gravity, limits, per_team_gains):
    rng = np.random.default_rng(7)
    args = _random_law_inputs(rng, gravity, limits, per_team_gains)
    shapes = jax.eval_shape(adjoint.control_and_plant, *args)
    cot = jax.tree.map(lambda a: jnp.asarray(rng.standard_normal(a.shape)), shapes)

    @jax.jit
    def both(args, cot):
        (out, pull), (out_hand, pull_hand) = (jax.vjp(f, *args) for f in (adjoint.control_and_plant,
                                                                          adjoint.control_and_plant_hand_vjp))
        return out, pull(cot), out_hand, pull_hand(cot)

    out, ref, out_hand, got = both(args, cot)
    w2 = np.asarray(out[0]["w2"])
    assert (w2 < float(jnp.min(args[0]["w0"])) ** 2).any() and (w2 > float(jnp.max(args[0]["w0"])) ** 2).any()
    if limits:  # some torques clipped, some not
        tau = np.abs(np.asarray(out[0]["tau1"]))
        assert (tau > np.asarray(args[3][0])).any() and (tau < np.asarray(args[3][0])).any()
    assert jax.tree.structure(got) == jax.tree.structure(ref)
    # The custom_vjp wrapper's primal output (its forward shares the function's
    # code; the old inline closed form's values: tests/test_closed_form.py).
    assert _max_rel_diff(out_hand, out) < 1e-14
    assert _max_rel_diff(got, ref) < 1e-12


def test_field_with_the_hand_vjp_equals_jax_vjp(sim2):
    """The whole closed-form field on batch-minor columns (a batch of B
    perturbed teams), hand VJP against JAX's: cotangents of every gain, the
    damping parameters, the true dynamic parameters and every column."""
    rng = np.random.default_rng(11)
    p = sim2.params
    gains = p.gains.replace(**{k: float(getattr(p.gains, k)) * (1.0 + 0.1 * i)
                               for i, k in enumerate(("k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"))})
    y = {k: jnp.asarray(np.asarray(v)[:, None] + 0.3 * rng.standard_normal((N, B)))
         for k, v in closed_form.unpack(sim2.state0).items()}
    t = jnp.asarray(0.4)

    def field(hand):
        def f(gains, w0, mu0, a_d, y):
            dy, aux = closed_form.c29_rates(p.replace(gains=gains, w0=w0, mu0=mu0, a_d=a_d), y, t, hand_vjp=hand)
            return dy, aux.tau
        return f

    args = (gains, p.w0 * 3.0, p.mu0, p.a_d, y)  # w0 raised so the damping terms take part
    shapes = jax.eval_shape(field(False), *args)
    cot = jax.tree.map(lambda a: jnp.asarray(rng.standard_normal(a.shape)), shapes)

    @jax.jit
    def both(args, cot):
        (out, pull), (out_hand, pull_hand) = (jax.vjp(field(h), *args) for h in (False, True))
        return out, pull(cot), out_hand, pull_hand(cot)

    out, ref, out_hand, got = both(args, cot)
    assert _max_rel_diff(out_hand, out) < 1e-14  # the wrapper's primal, as above
    assert _max_rel_diff(got, ref) < 1e-12
