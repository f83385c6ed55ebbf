"""Bare prototype of the hot path: fixed-step RK4 of the closed-form
controller (29) network (:mod:`_closed_form`) on tuples of ``(B, N)`` or
``(N, B)`` arrays, as one ``lax.scan`` over save intervals of an inner
``lax.scan`` over steps, the structure of ``mrmjax.rollout`` with ``RK4`` but
without health, saving or the State pytree.

Not part of the library (whose hot path, ``mrmjax/_closed_form.py``, came
from it): it measures how far the library is from a bare loop.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

import _closed_form as cf


def rollout(p: dict, y0: tuple, horizon: float, dt: float, save_every: float, unroll: int = 1,
            barriers: bool = True, agents_first: bool = False, angle_sum: bool = False):
    """``(final components, saved tracking-error norms (T, B, N), min w (B, N))``.

    ``p`` from ``_closed_form.params_dict(params, jnp)``; ``y0`` a tuple of
    ``(B, N)`` (or ``(N,)``) arrays as ``_closed_form.COMPONENTS`` (``(N, B)``
    with ``agents_first``, ``p`` built the same way). ``barriers``: fusion
    barriers inside the vector field and between RK4 stages
    (:func:`_closed_form.fusion_barrier`); ``angle_sum``: four
    transcendentals per evaluation instead of six.
    """
    bar = cf.fusion_barrier if barriers else None
    n_int = int(round(horizon / save_every))
    n_sub = max(1, round(save_every / dt))
    dtype = y0[0].dtype
    h = jnp.asarray(save_every / n_sub, dtype)

    def interval(carry, k):
        y, mw = carry
        t_k = k * jnp.asarray(save_every, dtype)

        def sub(c, j):
            y, mw = c
            y, w = cf.rk4_step(jnp, p, y, t_k + j * h, h, bar, agents_first, bar, angle_sum)
            return (y, jnp.minimum(mw, w)), None

        (y, mw), _ = jax.lax.scan(sub, (y, mw), jnp.arange(n_sub, dtype=dtype), unroll=unroll)
        t1 = t_k + jnp.asarray(save_every, dtype)
        x, yy = cf.task_position(jnp, p, y)
        th = p["om"] * t1 + p["ph"]
        err = jnp.hypot(x - p["cx"] - p["rad"] * jnp.cos(th), yy - p["cy"] - p["rad"] * jnp.sin(th))
        return (y, mw), err

    mw0 = jnp.full(y0[0].shape, jnp.inf, dtype)
    (y, mw), errs = jax.lax.scan(interval, (y0, mw0), jnp.arange(n_int, dtype=dtype))
    return y, errs, mw
