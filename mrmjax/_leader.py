"""The virtual leader ``X0(t)`` (spec sections 3 and 8).

A leader is a pytree with a ``derivatives(t, order)`` method returning the
stack ``[X0, Ẋ0, Ẍ0, ...]`` of shape ``(order + 1, n_x)``. :class:`Circle` (2-D)
and :class:`PlaneCircle` (3-D) have them in closed form; :class:`LeaderFunction` wraps any JAX function of ``t``
and gets them by forward-mode autodiff.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Circle:
    """``X0(t) = center + radius [cos(ω t + φ), sin(ω t + φ)]``; the paper's is
    ``center = [1, 1]``, ``radius = 0.5``, ``ω = 1``, ``φ = 0``."""

    center: jax.Array
    radius: jax.Array
    omega: jax.Array
    phase: jax.Array

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, 2)``; for an array ``t``, ``(order + 1, 2) + t.shape``."""
        center = jnp.reshape(self.center, self.center.shape + (1,) * jnp.ndim(t))
        out = _turns(self, t, order)
        return jnp.stack([center + out[0]] + out[1:])


def _turns(circle, t, order: int) -> list:
    """``[r [cos, sin](θ), r ω [cos, sin](θ + π/2), ...]``, ``θ = ω t + φ``, each
    ``(2,) + t.shape``: d^k/dt^k [cos, sin](θ) = ω^k [cos, sin](θ + k π/2), the
    pair turning a quarter turn each time."""
    theta = circle.omega * t + circle.phase
    c, s = jnp.cos(theta), jnp.sin(theta)
    out = [circle.radius * jnp.stack([c, s])]
    for k in range(1, order + 1):
        c, s = -s, c
        out.append(circle.radius * circle.omega**k * jnp.stack([c, s]))
    return out


def paper_circle(dtype=jnp.float64) -> Circle:
    return Circle(jnp.asarray([1.0, 1.0], dtype), jnp.asarray(0.5, dtype), jnp.asarray(1.0, dtype), jnp.asarray(0.0, dtype))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PlaneCircle:
    """A circle in a plane of space: ``X0(t) = center + radius (cos(ω t + φ) u
    + sin(ω t + φ) v)`` with ``u, v`` orthonormal (3,) axes of the plane
    (:func:`plane_circle` builds them from its normal)."""

    center: jax.Array
    radius: jax.Array
    omega: jax.Array
    phase: jax.Array
    u: jax.Array
    v: jax.Array

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        """``(order + 1, 3)``; for an array ``t``, ``(order + 1, 3) + t.shape``."""
        ex = lambda a: jnp.reshape(a, a.shape + (1,) * jnp.ndim(t))
        out = [ex(self.u) * cs[0] + ex(self.v) * cs[1] for cs in _turns(self, t, order)]
        return jnp.stack([ex(self.center) + out[0]] + out[1:])


def plane_circle(center, radius, omega, phase, normal=(0.0, 0.0, 1.0), dtype=jnp.float64) -> PlaneCircle:
    """A :class:`PlaneCircle` about ``normal``: ``u`` is the base x axis projected
    onto the plane (the y axis where the normal is near x), ``v = n × u``; the
    circle runs counter-clockwise seen from the tip of ``normal``."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    e = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = e - (e @ n) * n
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    as_ = lambda x: jnp.asarray(x, dtype)
    return PlaneCircle(as_(center), as_(radius), as_(omega), as_(phase), as_(u), as_(v))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LeaderFunction:
    """Any JAX function ``fn(t) -> X0`` (shape ``(n_x,)``); derivatives by
    nested forward-mode AD. ``fn`` is static: a new function recompiles."""

    fn: Callable = dataclasses.field(metadata=dict(static=True))

    def derivatives(self, t: jax.Array, order: int = 1) -> jax.Array:
        fns = [self.fn]
        for _ in range(order):
            fns.append(jax.jacfwd(fns[-1]))
        return jnp.stack([f(t) for f in fns])


def observer_bounds(leader, k1: float, horizon: float, *, n_grid: int = 4001) -> tuple[float, float]:
    """The constants of Eq. (16): ``c1 = sup ‖φ_d‖`` and ``c2 = sup ‖φ̇_d‖`` over
    ``[0, horizon]``, ``φ_d = −X0⃛ − (k1 + 1) Ẍ0`` (spec section 3).

    Evaluated on a grid of ``n_grid`` points (exact for the circle, whose norms
    are constant); eager, for reports and checks.
    """
    ts = jnp.linspace(0.0, horizon, n_grid, dtype=jnp.float64)
    d = jax.vmap(lambda t: leader.derivatives(t, 4))(ts)  # (T, 5, n_x)
    phi = -d[:, 3] - (k1 + 1) * d[:, 2]
    phi_dot = -d[:, 4] - (k1 + 1) * d[:, 3]
    return float(np.max(np.linalg.norm(phi, axis=-1))), float(np.max(np.linalg.norm(phi_dot, axis=-1)))
