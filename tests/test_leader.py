"""Leader trajectory: analytic derivatives, autodiff derivatives, Eq. (16) bounds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax


def test_circle_derivatives_match_autodiff():
    circle = mrmjax.paper_circle()
    generic = mrmjax.LeaderFunction(lambda t: jnp.stack([1 + 0.5 * jnp.cos(t), 1 + 0.5 * jnp.sin(t)]))
    for t in (0.0, 0.7, 3.0):
        np.testing.assert_allclose(circle.derivatives(jnp.asarray(t), 4), generic.derivatives(jnp.asarray(t), 4), atol=1e-13)


def test_observer_bounds_closed_form():
    """Spec section 3: for the paper's circle and k1 = 2, c1 = c2 = 0.5 √10."""
    c1, c2 = mrmjax.observer_bounds(mrmjax.paper_circle(), 2.0, 20.0)
    assert c1 == pytest.approx(0.5 * np.sqrt(10), rel=1e-9)
    assert c2 == pytest.approx(0.5 * np.sqrt(10), rel=1e-9)


def test_circle_derivatives_broadcast_over_array_t():
    """An array ``t`` gives its axes last, equal to mapping over it."""
    c = mrmjax.paper_circle()
    ts = jnp.linspace(0.0, 7.0, 5)
    np.testing.assert_allclose(c.derivatives(ts, 3), jnp.moveaxis(jax.vmap(lambda t: c.derivatives(t, 3))(ts), 0, -1),
                               rtol=0, atol=1e-15)
    # The quarter-turn recursion is the k-th derivative of cos and sin.
    t = jnp.asarray(0.7)
    np.testing.assert_allclose(c.derivatives(t, 4)[4], 0.5 * jnp.stack([jnp.cos(t), jnp.sin(t)]), atol=1e-15)


def test_plane_circle_in_its_plane_and_its_derivatives():
    """A circle in a tilted plane: every point at ``radius`` from the centre
    in the plane ⟂ normal, counter-clockwise seen from the normal, and its
    derivatives (also over an array ``t``) those of autodiff; with normal z it
    is the planar circle with z = centre z."""
    n = np.array([0.3, -0.2, 1.0])
    c = mrmjax.plane_circle([0.4, 0.1, 0.5], 0.2, 1.3, 0.4, n)
    ts = jnp.linspace(0.0, 5.0, 7)
    x = c.derivatives(ts, 1)
    rel = x[0] - c.center[:, None]
    np.testing.assert_allclose(np.linalg.norm(rel, axis=0), 0.2, rtol=1e-14)
    np.testing.assert_allclose(n @ np.asarray(rel), 0.0, atol=1e-14)
    assert np.all(np.cross(rel.T, x[1].T) @ n > 0)
    fn = lambda t: c.center + 0.2 * (jnp.cos(1.3 * t + 0.4) * c.u + jnp.sin(1.3 * t + 0.4) * c.v)
    both = jax.jit(lambda t: (c.derivatives(t, 4), mrmjax.LeaderFunction(fn).derivatives(t, 4)))(jnp.asarray(0.9))
    np.testing.assert_allclose(*both, atol=1e-13)
    np.testing.assert_allclose(c.derivatives(ts, 2)[:, :, 3], c.derivatives(ts[3], 2), atol=1e-15)
    flat = mrmjax.plane_circle([1.0, 1.0, 0.3], 0.5, 1.0, 0.0)
    np.testing.assert_allclose(flat.derivatives(jnp.asarray(0.7), 3)[:, :2], mrmjax.paper_circle().derivatives(jnp.asarray(0.7), 3),
                               atol=1e-15)
