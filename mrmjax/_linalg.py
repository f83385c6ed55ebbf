"""Small dense algebra in closed form where the size is known (2×2), with a
general fallback, and the singularity-robust inverse of spec section 6."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def det(a: jax.Array) -> jax.Array:
    if a.shape == (2, 2):
        return a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return jnp.linalg.det(a)


def solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a⁻¹ b`` for a square ``a``; Cramer's rule for 2×2."""
    if a.shape == (2, 2):
        d = det(a)
        inv = jnp.array([[a[1, 1], -a[0, 1]], [-a[1, 0], a[0, 0]]]) / d
        return inv @ b
    return jnp.linalg.solve(a, b)


def sr_inverse(j: jax.Array, w0: jax.Array, mu0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Singularity-robust inverse (spec section 6): ``Ĵᵀ (Ĵ Ĵᵀ + μ² I)⁻¹`` with
    ``μ² = μ0² (1 − (w / w0)²)`` for ``w < w0`` and ``μ = 0`` above, which is the
    exact ``Ĵ⁻¹`` there. ``w = √det(Ĵ Ĵᵀ)`` (= ``|det Ĵ|`` when square).

    One formula for both zones, so it is continuous at ``w = w0``, finite at
    ``w = 0`` and differentiable in every direction AD takes.

    Returns:
      ``(inverse, w)``.
    """
    jjt = j @ j.T
    w2 = det(jjt)
    mu2 = mu0**2 * jnp.maximum(0.0, 1.0 - w2 / w0**2)
    eye = jnp.eye(jjt.shape[0], dtype=j.dtype)
    inv = j.T @ solve(jjt + mu2 * eye, eye)
    # w is reported, never differentiated (sqrt' is infinite at a singularity).
    return inv, jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(w2, 0.0)))


@jax.custom_jvp
def max_last(a):
    """``jnp.max`` over the last axis, its derivative at the argmax entry."""
    return jnp.max(a, axis=-1)


@max_last.defjvp
def _max_last_jvp(primals, tangents):
    # jnp.max's own derivative divides by the number of entries equal to the
    # maximum, which XLA can make 0 (an infinite gradient) by computing the
    # entries twice and rounding the copies differently (measured: controller
    # (43)'s peak-torque gradient at XLA's optimisation level 0). The entry at
    # argmax carries the whole derivative instead; the value is jnp.max's.
    (a,), (da,) = primals, tangents
    return max_last(a), jnp.take_along_axis(da, jnp.argmax(a, axis=-1, keepdims=True), axis=-1)[..., 0]
