"""The fixed-step RK4 branch of ``mrmjax.rollout`` rebuilt from the public API
(``mrmjax.evaluate``, ``mrmjax.rk4_step``), with the knobs the proposed
``mrmjax/solvers/_rollout.py`` changes would add, so their effect is measured on the
library's own vector field:

* ``step_checkpoint``: ``jax.checkpoint`` around each RK4 step, so reverse
  mode stores one state per step (not every intermediate of four vector-field
  evaluations) and recomputes the step in the backward pass;
* ``unroll``: ``lax.scan`` unrolling of the inner step loop.

Health bookkeeping is reduced to the minimum ``w`` (as in the library).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax


def rollout_rk4(params, state0, horizon: float, dt: float, save_every: float, save, *,
                step_checkpoint: bool = False, interval_checkpoint: bool = False, unroll: int = 1):
    """``(saved (T + 1, ...), final state, min w (N,))``."""
    n_int = int(round(horizon / save_every))
    n_sub = max(1, round(save_every / dt))
    dtype = jnp.result_type(*jax.tree.leaves(state0))
    h = jnp.asarray(save_every / n_sub, dtype)
    f = lambda y, t: mrmjax.evaluate(params, y, t)

    def step(y, t):
        return mrmjax.rk4_step(f, y, t, h)

    if step_checkpoint:
        step = jax.checkpoint(step)

    def interval(carry, k):
        y, mw = carry
        t_k = k * jnp.asarray(save_every, dtype)

        def sub(c, j):
            y, mw = c
            y, aux = step(y, t_k + j * h)
            return (y, jnp.minimum(mw, aux.w)), None

        (y, mw), _ = jax.lax.scan(sub, (y, mw), jnp.arange(n_sub, dtype=dtype), unroll=unroll)
        return (y, mw), save(params, y, t_k + jnp.asarray(save_every, dtype))

    if interval_checkpoint:
        interval = jax.checkpoint(interval)
    mw0 = jnp.full((params.n_agents,), jnp.inf, dtype)
    first = save(params, state0, jnp.asarray(0.0, dtype))
    (y, mw), out = jax.lax.scan(interval, (state0, mw0), jnp.arange(n_int, dtype=dtype))
    saved = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, out)
    return saved, y, mw
