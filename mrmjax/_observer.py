"""Distributed velocity observer, Eqs. (8)-(9) (spec section 3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def sign(x: jax.Array, eps: float = 0.0) -> jax.Array:
    """``sgn`` with ``sgn(0) = 0``; ``eps > 0`` gives the smooth ``tanh(x / eps)``
    used only for gradient-based tuning, never for reporting."""
    if eps > 0.0:
        return jnp.tanh(x / eps)
    return jnp.sign(x)


def observer(vhat: jax.Array, xi: jax.Array, vbar: jax.Array, k1, k2, k3, sign_eps: float = 0.0):
    """Eq. (8): ``dv̂/dt = −(k1 + 1) v̂ − ξ``, ``dξ/dt = k2 v̄ + k3 sgn(v̄)``.

    ``v̄`` is Eq. (9), the observer's consensus error
    ``Σ_j A_ij (v̂_i − v̂_j) + b_i (v̂_i − Ẋ0)``. Element-wise, so it serves one
    agent or the stacked team alike.

    Returns:
      ``(dv̂/dt, dξ/dt)``.
    """
    dvhat = -(k1 + 1.0) * vhat - xi
    dxi = k2 * vbar + k3 * sign(vbar, sign_eps)
    return dvhat, dxi
