"""Rollouts: the whole network as one ``jax.lax.scan`` over save intervals.

``rollout(params, state0, horizon, ...)`` is pure and traceable (vmap it over
scenarios, differentiate it with the fixed-step integrator); :func:`simulate`
is its jitted entry point.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax.solvers._checkpoint import SegmentPlan, minimal_plan, peak_bytes, plan_segments
from mrmjax.solvers._field import system_for
from mrmjax._linalg import max_last
from mrmjax.network._graph import SwitchingGraph
from mrmjax.solvers._integrate import (RK4, STABILITY_LIMIT, Adaptive, dp5_step, fusion_barrier, located_dp5_step, rk4_step,
                               segments, spectral_radius, switched_rk4_step, tree_finite, tree_norm)
from mrmjax.solvers._sampled import SampledField, check_sizes, grid, record_of
from mrmjax.network._system import Params, State, records


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Health:
    """How a trajectory went, as values (one per trajectory under ``vmap``).

    Attributes:
      nonfinite: some saved or final value is NaN or inf.
      stalled: the adaptive integrator gave up (step below ``h_min`` or
        ``max_steps`` in one save interval); the state is then NaN.
      min_w: (N,) smallest ``|det Ĵ|`` per agent, at step starts.
      damping_active: (N,) the singularity-robust inverse damped at some step
        (``min_w < w0``).
      accepted_steps, rejected_steps: step counts (rejections: adaptive only).
      min_step: smallest accepted step (adaptive: that the error and stability
        tests chose, not one ended by a switch or a save time).
      peak_torque: (N,) largest ``|τ|`` per agent at any step start (the
        start-up peak lasts a few ms, shorter than a save interval).
      saturated: (N,) fraction of the horizon during which the commanded
        ``τ`` exceeds ``Params.tau_max`` at some joint of the agent, from the
        accepted steps' starts, each weighted by its length (RK4 with one
        step per save interval: the fraction of saved samples before the
        last; a sampled controller: the fraction of control samples); 0
        without limits.
    """

    nonfinite: jax.Array
    stalled: jax.Array
    min_w: jax.Array
    damping_active: jax.Array
    accepted_steps: jax.Array
    rejected_steps: jax.Array
    min_step: jax.Array
    peak_torque: jax.Array
    saturated: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Solution:
    """``ts`` (T,) save times; ``ys`` what ``save`` returned, stacked (T, ...);
    ``final`` the state at the horizon; ``health`` a :class:`Health`."""

    ts: jax.Array
    ys: Any
    final: State
    health: Health


def default_save(params: Params, state: State, t: jax.Array) -> dict:
    """The ``.npz`` fields (:func:`mrmjax.network._system.records`), ``tau`` the
    commanded torque of the field at ``state``."""
    return records(params, state, t, system_for(params).state.rates(state, t)[1].tau)


def _peak(aux):
    """The largest ``|τ|`` per agent (its derivative: :func:`~mrmjax._linalg.max_last`)."""
    return max_last(jnp.abs(aux.tau))


def _saturated(aux, tau_max):
    """Whether some joint's commanded ``τ`` exceeds its limit, per agent
    (shaped like ``aux.w``); ``tau_max`` laid out like ``aux.tau``, or None."""
    if tau_max is None:
        return jnp.zeros_like(aux.w)
    return jnp.any(jnp.abs(aux.tau) > tau_max, axis=-1).astype(aux.w.dtype)


def _n_intervals(horizon: float, save_every: float) -> int:
    n_int = int(round(horizon / save_every))
    if n_int < 1 or abs(n_int * save_every - horizon) > 1e-9 * max(1.0, horizon):
        raise ValueError(f"horizon = {horizon} must be a positive whole multiple of save_every = {save_every}")
    return n_int


def _nan_like(y):
    return jax.tree.map(lambda a: jnp.full_like(a, jnp.nan), y)


def rollout(params: Params, state0: State, horizon: float, *, save_every: float = 0.01,
            integrator: RK4 | Adaptive = Adaptive(), save: Callable = default_save) -> Solution:
    """Integrate the network from ``t = 0`` to ``horizon``, saving every
    ``save_every`` seconds (``horizon`` and ``save_every`` are static: they fix
    the number of samples).

    Args:
      params: :class:`Params`.
      state0: :class:`State` at ``t = 0`` (see :func:`mrmjax.initial_state`).
      horizon, save_every: seconds; ``horizon / save_every`` must be whole.
      integrator: :class:`Adaptive` (default, adapts to the stiff start) or
        :class:`RK4` (fixed steps, for gradients and sweeps); ignored with
        ``params.sampling`` (a sampled controller: the plant takes its fixed
        sub-steps, :mod:`mrmjax.solvers._sampled`).
      save: ``save(params, state, t) -> pytree`` recorded at each sample
        (sampled: :func:`default_save` records the torque commanded at the
        last control sample at or before ``t``; a save of your own with a
        ``tau`` parameter is called ``save(params, state, t, tau=...)`` with
        it; one that computes a torque itself gets the continuous field's).
    """
    n_int = _n_intervals(horizon, save_every)
    dtype = jnp.result_type(*jax.tree.leaves(state0))
    if params.sampling is not None:  # a digital controller (spec section 10): the integrator does not apply
        y, stats, saved, counts = _sampled(params, state0, horizon, save_every, save, dtype)
        health = _health(tree_finite(y) & tree_finite(saved), counts, stats, horizon, params.w0)
        ts = jnp.arange(n_int + 1, dtype=dtype) * jnp.asarray(save_every, dtype)
        return Solution(ts=ts, ys=saved, final=y, health=health)
    first = save(_in_force(params, 0.0), state0, jnp.asarray(0.0, dtype))

    if isinstance(integrator, RK4):
        layout = system_for(params).fixed  # the layout does not depend on the graph in force

        def fields(t_mid):
            p = _in_force(params, t_mid)
            field = system_for(p).fixed
            return field, lambda y, t: save(p, field.to_state(y, state0), t)

        y, stats, saved, counts = _fixed_steps(fields, layout.to_y(state0), horizon, save_every, integrator, first,
                                               dtype, _locates(params, integrator), params.tau_max)
        y = layout.to_state(y, state0)
    elif isinstance(integrator, Adaptive):
        located = integrator.locate_switches and params.law.locates

        def fields(t_mid):
            p = _in_force(params, t_mid)
            return p, system_for(p).state

        y, stats, saved, counts = _spectral(fields, located, params, state0, n_int, save_every, integrator,
                                            save, first, dtype)
    else:
        raise TypeError(f"integrator must be RK4 or Adaptive, got {type(integrator).__name__}")

    health = _health(tree_finite(y) & tree_finite(saved), counts, stats, horizon, params.w0)
    ts = jnp.arange(n_int + 1, dtype=dtype) * jnp.asarray(save_every, dtype)
    return Solution(ts=ts, ys=saved, final=y, health=health)


def _sampled(params: Params, state0: State, horizon: float, save_every: float, save: Callable, dtype):
    """The sampled controller (spec section 10) through the same fixed-step
    driver as RK4 (:func:`_fixed_steps`), its step one chunk of a control
    period (:class:`~mrmjax.solvers._sampled.SampledField`): ``(final, stats,
    saved, counts)``, ``counts`` the plant's RK4 sub-steps. A record at a
    sample time holds the state before that sample's update and the torque
    it commands; between samples, the plant where it is, the law's state as
    the last sample left it, the torque held."""
    smp = params.sampling
    n_samples, per_save, per_sample = grid(horizon, save_every, smp.period, smp.substeps)
    check_sizes(smp, state0.q.shape[0])
    record = record_of(None if save is default_save else save)
    n_int = _n_intervals(horizon, save_every)
    plan = [(n_int, per_save if per_sample == 1 else 1, smp.period / per_sample)]

    field = SampledField(params, per_sample)  # it takes the graph in force at each sample itself

    def fields(t_mid):
        p = _in_force(params, t_mid)
        return field, lambda y, t: record(p, y.state, t, y.tau)

    p0 = _in_force(params, jnp.asarray(0.0, dtype))
    y0 = field.start(state0)
    first = record(p0, state0, jnp.asarray(0.0, dtype), y0.tau)
    y, stats, saved, _ = _fixed_steps(fields, y0, horizon, save_every, None, first, dtype, False, params.tau_max, plan)
    counts = (jnp.asarray(n_samples * smp.substeps), jnp.asarray(0), jnp.asarray(smp.period / smp.substeps, dtype),
              jnp.asarray(False))
    return y.state, stats, saved, counts


def _health(finite, counts, stats, horizon, w0) -> Health:
    accepted, rejected, min_h, stalled = counts
    min_w, peak, sat_time = stats
    return Health(nonfinite=~finite, stalled=stalled, min_w=min_w, damping_active=min_w < w0,
                  accepted_steps=accepted, rejected_steps=rejected, min_step=min_h, peak_torque=peak,
                  saturated=sat_time / horizon)


def _in_force(params: Params, t) -> Params:
    """``params`` with the graph in force at ``t`` (the same params for a fixed
    graph; :class:`~mrmjax.SwitchingGraph`). The integrators take it at the
    middle of each save interval, whose ends are step ends."""
    return params.replace(graph=params.graph.active(t))


def _locates(params, integrator: RK4) -> bool:
    """Whether fixed steps locate the observer's switches (:func:`switched_rk4_step`):
    asked for, and the law declares switches to locate with its sign exact
    (:attr:`mrmjax.laws.Law.locates`)."""
    return integrator.locate_switches and params.law.locates


def _stepper(field, remat: bool, located: bool):
    """One RK4 step of ``field`` (:func:`switched_rk4_step` if ``located``);
    ``remat``: rematerialised, so the backward pass keeps its input state,
    not every stage's intermediates, and recomputes the step. The stages
    are apart or in a loop as the field asks (``field.unroll_rk4``)."""
    if hasattr(field, "step"):  # a field that steps itself (a sampled controller's chunk)
        return field.step
    f, unroll = field.rates, field.unroll_rk4
    if located:
        step = lambda y, t, h: switched_rk4_step(f, field.switching, field.per_member, y, t, h, fusion_barrier, unroll)
    else:
        step = lambda y, t, h: rk4_step(f, y, t, h, fusion_barrier, unroll)
    return jax.checkpoint(step) if remat else step


def _substep(step, t_k, h_arr, tau_max):
    """The inner scan's body: step ``j`` of the interval from ``t_k``, with the health statistics."""
    def sub(c, j):
        y, (mw, pt, st) = c
        y, aux = step(y, t_k + j * h_arr, h_arr)
        return (y, (jnp.fmin(mw, aux.w), jnp.fmax(pt, _peak(aux)), st + h_arr * _saturated(aux, tau_max))), None
    return sub


def _fixed_steps(fields, y0, horizon, save_every, integrator: RK4 | None, first, dtype, located=False, tau_max=None,
                 plan=None):
    """The RK4 plan of :func:`segments` as scans over save intervals of scans
    over steps from ``y0`` (the fields' layout): ``(y, (min_w, peak, saturated
    time), saved, counts)``.

    ``fields(t) -> (field, save_at)`` with the graph in force at ``t`` (the
    middle of a save interval): the :class:`~mrmjax.network._system.Field` integrated
    there, and ``save_at(y, t)``, which records a sample. With ``located``
    every step is a :func:`switched_rk4_step`. ``tau_max`` is laid out like
    ``aux.tau`` (or None). With ``integrator.checkpoint`` the backward pass
    follows :func:`_checkpoint_plans`. ``plan``: ``[(n_intervals, n_steps,
    h), ...]`` in place of the integrator's, for a field that steps itself
    (``field.step(y, t, h) -> (y, aux)``: the sampled controller), without
    checkpoints."""
    inf = jnp.asarray(jnp.inf, dtype)
    stepper = lambda field, remat: _stepper(field, remat, located)
    substep = lambda step, t_k, h_arr: _substep(step, t_k, h_arr, tau_max)
    w_shape = fields(jnp.asarray(0.0, dtype))[0].agent_shape(y0)
    stats = (jnp.full(w_shape, inf), jnp.zeros(w_shape, dtype), jnp.zeros(w_shape, dtype))
    if plan is None:
        plan = segments(integrator, horizon, save_every)
        plans = _checkpoint_plans(integrator, plan, lambda remat: _step_bytes(fields, (y0, stats), remat, dtype,
                                                                               plan[0][2], located, tau_max))
    else:  # a field that steps itself, on its own plan: no checkpoints
        plans = [SegmentPlan(step=False, interval=False) for _ in plan]
    y, steps, min_h, chunks = y0, 0, inf, []
    offset = 0
    for (n_seg, n_sub, h), cp in zip(plan, plans):
        h_arr = jnp.asarray(h, dtype)

        def interval(carry, k, n_sub=n_sub, h_arr=h_arr, remat=cp.step):
            t_k = k * jnp.asarray(save_every, dtype)
            field, save_at = fields(t_k + 0.5 * jnp.asarray(save_every, dtype))
            carry, _ = jax.lax.scan(substep(stepper(field, remat), t_k, h_arr), carry, jnp.arange(n_sub, dtype=dtype))
            return carry, save_at(carry[0], t_k + jnp.asarray(save_every, dtype))

        ks = jnp.arange(offset, offset + n_seg, dtype=dtype)
        if cp.interval:
            interval = jax.checkpoint(interval)
        if cp.block:
            # Blocks of intervals, each rematerialised: the backward pass keeps
            # one state per block, and one block's intervals at a time.
            block = cp.block
            n_main = n_seg - n_seg % block
            blocked = jax.checkpoint(lambda c, kb, body=interval: jax.lax.scan(body, c, kb))
            carry, out = jax.lax.scan(blocked, (y, stats), ks[:n_main].reshape(n_main // block, block))
            out = jax.tree.map(lambda a: a.reshape((n_main,) + a.shape[2:]), out)
            if n_main < n_seg:  # the remainder (< block intervals), one level
                carry, rest = jax.lax.scan(interval, carry, ks[n_main:])
                out = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), out, rest)
            y, stats = carry
        else:
            (y, stats), out = jax.lax.scan(interval, (y, stats), ks)
        chunks.append(out)
        offset += n_seg
        steps += n_seg * n_sub
        min_h = jnp.minimum(min_h, h_arr)
    saved = jax.tree.map(lambda a, *bs: jnp.concatenate([a[None], *bs]), first, *chunks)
    return y, stats, saved, (jnp.asarray(steps), jnp.asarray(0), min_h, jnp.asarray(False))


def _nbytes(tree) -> int:
    return sum(math.prod(a.shape) * jnp.dtype(a.dtype).itemsize for a in jax.tree.leaves(tree))


def _step_bytes(fields, carry, remat: bool, dtype, h: float, located: bool, tau_max) -> int:
    """What the backward pass keeps for one RK4 step (with its health
    statistics, :func:`_substep`): the residuals of its VJP, from shapes alone
    (nothing runs); ``remat``: of the rematerialised step (its input).
    Memoised per field structure and shapes (it traces the step's VJP for
    every gradient program otherwise: docs/testing.md)."""
    field, _ = fields(jnp.asarray(0.0, dtype))
    memo = _structure_key((located, tau_max, field, carry, remat, jnp.dtype(dtype).name, float(h)))
    if memo is not None and memo in _STEP_BYTES:
        return _STEP_BYTES[memo]
    sub = _substep(_stepper(field, remat, located), jnp.asarray(0.0, dtype), jnp.asarray(h, dtype), tau_max)
    pullback = jax.eval_shape(lambda c: jax.vjp(lambda c_: sub(c_, jnp.asarray(0.0, dtype))[0], c)[1], carry)
    out = _nbytes(pullback)
    if memo is not None and len(_STEP_BYTES) < 512:
        _STEP_BYTES[memo] = out
    return out


_STEP_BYTES: dict = {}


def _structure_key(obj):
    """A hashable key of ``obj`` by structure: pytree nodes by their treedef
    (static fields included), array leaves (tracers too) by shape, dtype and
    weak type, other dataclasses field by field, other values as themselves;
    None where something cannot be hashed (then nothing is memoised)."""
    def walk(x):
        leaves, treedef = jax.tree.flatten(x)
        if not (treedef.num_leaves == 1 and treedef.num_nodes == 1):  # a pytree node
            return (treedef, tuple(walk(a) for a in leaves))
        if isinstance(x, (jax.Array, np.ndarray, np.generic)):
            weak = bool(getattr(jax.typeof(x), "weak_type", False)) if isinstance(x, jax.Array) else False
            return ("array", tuple(x.shape), jnp.result_type(x).name, weak)
        if dataclasses.is_dataclass(x) and not isinstance(x, type):  # not a pytree: field by field
            return (type(x),) + tuple((f.name, walk(getattr(x, f.name))) for f in dataclasses.fields(x))
        return x

    try:
        key = walk(obj)
        hash(key)
        return key
    except TypeError:
        return None


def _checkpoint_plans(integrator: RK4, plan, step_bytes) -> list[SegmentPlan]:
    """One :class:`~mrmjax.solvers._checkpoint.SegmentPlan` per segment of ``plan``:
    none without ``integrator.checkpoint``; the three levels of
    :func:`~mrmjax.solvers._checkpoint.minimal_plan` without a memory budget; else
    :func:`~mrmjax.solvers._checkpoint.plan_segments` from ``step_bytes(remat)``."""
    if not integrator.checkpoint:
        return [SegmentPlan(step=False, interval=False) for _ in plan]
    if integrator.memory_budget is None:
        return [minimal_plan(n) for n, _, _ in plan]
    return plan_segments([(n, m) for n, m, _ in plan], step_bytes(True), step_bytes(False),
                         integrator.memory_budget * 2**20)


def rollout_batch(params: Params, states: State, horizon: float, *, save_every: float = 0.01,
                  integrator: RK4 | Adaptive = Adaptive(), save: Callable = default_save,
                  batch_params: bool = False) -> Solution:
    """:func:`rollout` over a batch: ``vmap(rollout)`` over the leading axis of
    ``states`` (and of every ``params`` leaf with ``batch_params``); every leaf
    of the :class:`Solution` has that leading batch axis.

    With :class:`RK4` (continuous model), the batch is the MINOR axis of every
    array of its :class:`~mrmjax.network._system.System`'s batched field (the closed
    form's columns ``(N, B)`` for controller (29) on planar arms, the generic
    pipeline's component-major ``(*c, N, B)`` otherwise), so element-wise
    loops run over the agents and the batch together; the results equal
    ``vmap(rollout)`` to round-off. The adaptive integrator and a sampled
    controller are ``vmap(rollout)``.
    """
    p_axis = 0 if batch_params else None
    system = system_for(params)
    batch = states.q.shape[0]
    if not (isinstance(integrator, RK4) and system.batched is not None) or params.sampling is not None:
        if isinstance(integrator, RK4) and integrator.memory_budget is not None:  # the budget is the whole batch's
            integrator = dataclasses.replace(integrator, memory_budget=integrator.memory_budget / batch)
        one = lambda p, s: rollout(p, s, horizon, save_every=save_every, integrator=integrator, save=save)
        return jax.vmap(one, in_axes=(p_axis, 0))(params, states)
    n_int = _n_intervals(horizon, save_every)
    dtype = jnp.result_type(*jax.tree.leaves(states))
    save_all = lambda p, st, t: jax.vmap(lambda p_, s: save(p_, s, t), in_axes=(p_axis, 0))(p, st)
    layout, fields, tau_max = _batched_fields(params, states, batch_params, save_all)
    first = save_all(_in_force(params, 0.0), states, jnp.asarray(0.0, dtype))
    y, stats, saved, counts = _fixed_steps(fields, layout.to_y(states), horizon, save_every, integrator, first, dtype,
                                           _locates(params, integrator), tau_max)
    final = layout.to_state(y, states)
    saved = jax.tree.map(lambda a: jnp.moveaxis(a, 0, 1), saved)  # (T + 1, B, ...) -> (B, T + 1, ...)
    member_finite = lambda a: jnp.all(jnp.isfinite(a).reshape(batch, -1), axis=1)
    finite = jnp.all(jnp.stack([member_finite(a) for a in jax.tree.leaves((final, saved))]), axis=0)
    w0 = params.w0[:, None] if batch_params else params.w0
    health = _health(finite, tuple(jnp.broadcast_to(c, (batch,)) for c in counts), tuple(a.T for a in stats), horizon, w0)
    ts = jnp.broadcast_to(jnp.arange(n_int + 1, dtype=dtype) * jnp.asarray(save_every, dtype), (batch, n_int + 1))
    return Solution(ts=ts, ys=saved, final=final, health=health)


def _batched_fields(params, states, batch_params: bool, save_all):
    """``(layout, fields, tau_max)`` of :func:`rollout_batch`'s batch-minor
    path: ``fields`` as :func:`_fixed_steps` takes it, ``tau_max`` laid out
    like the columns' ``aux.tau``, ``(N, B, n_q)`` (or None)."""
    layout = system_for(params).batched(batch_params)  # the layout does not depend on the graph in force

    def fields(t_mid):
        p = _in_force(params, t_mid)
        field = system_for(p).batched(batch_params)
        return field, lambda y, t: save_all(p, field.to_state(y, states), t)

    tau_max = params.tau_max
    if tau_max is not None:  # (N, n_q) or, batched, (B, N, n_q)
        tau_max = jnp.moveaxis(tau_max, 0, 1) if batch_params else tau_max[:, None, :]
    return layout, fields, tau_max


def checkpoint_schedule(params: Params, states: State, horizon: float, *, save_every: float = 0.01,
                        integrator: RK4, batch_params: bool = False) -> dict:
    """The checkpoint schedule that the reverse-mode gradient of
    ``rollout_batch(params, states, horizon, save_every=..., integrator=...)``
    follows (nothing is compiled): ``{"segments": [{"intervals",
    "steps_per_interval", "plan", "recomputations"}, ...], "state_bytes",
    "residual_bytes", "estimated_peak_bytes", "memory_budget"}``, the bytes
    for the whole batch (``state_bytes``: one step's kept input,
    ``residual_bytes``: one step's VJP residuals)."""
    if not isinstance(integrator, RK4):
        raise TypeError(f"integrator must be RK4 (reverse mode), got {type(integrator).__name__}")
    plan = segments(integrator, horizon, save_every)
    dtype = jnp.result_type(*jax.tree.leaves(states))
    located = _locates(params, integrator)
    system = system_for(params)
    found = []

    def measure_bytes(fields, y0, tau_max, scale=1):
        w_shape = fields(jnp.asarray(0.0, dtype))[0].agent_shape(y0)
        stats = (jnp.zeros(w_shape, dtype),) * 3
        found.extend(scale * _step_bytes(fields, (y0, stats), remat, dtype, plan[0][2], located, tau_max)
                     for remat in (True, False))

    if system.batched is not None:
        layout, fields, tau_max = _batched_fields(params, states, batch_params, None)
        measure_bytes(fields, layout.to_y(states), tau_max)
    else:  # vmap(rollout): one member's shapes, times the batch
        def member(p, s):
            fields = lambda t_mid: (system_for(_in_force(p, t_mid)).fixed, None)
            measure_bytes(fields, system_for(p).fixed.to_y(s), p.tau_max, states.q.shape[0])
            return jnp.zeros(())

        jax.eval_shape(jax.vmap(member, in_axes=(0 if batch_params else None, 0)), params, states)
    s_bytes, r_bytes = found
    plans = _checkpoint_plans(integrator, plan, lambda remat: s_bytes if remat else r_bytes)
    segs = [(n, m) for n, m, _ in plan]
    return {"segments": [{"intervals": n, "steps_per_interval": m, "plan": p.describe(),
                          "recomputations": p.recomputations} for (n, m), p in zip(segs, plans)],
            "state_bytes": s_bytes, "residual_bytes": r_bytes,
            "estimated_peak_bytes": peak_bytes(segs, plans, s_bytes, r_bytes),
            "memory_budget": integrator.memory_budget}


def _spectral(fields, located, params, state0, n_int, save_every, opts: Adaptive, save, first, dtype):
    """Adaptive stepping inside the scan: a ``while_loop`` per save interval.

    ``fields(t) -> (params, field)`` with the graph in force at ``t`` (the
    middle of a save interval): the :class:`~mrmjax.network._system.Field` (on the
    State) integrated there. With ``located`` every step is a
    :func:`located_dp5_step` (it ends at the observer's first sign switch,
    from ``field.switching_alone``), else a :func:`dp5_step`."""
    _, field0 = fields(jnp.asarray(0.0, dtype))
    horizon = n_int * save_every
    c = jnp.asarray(STABILITY_LIMIT, dtype)
    leaves, tdef = jax.tree.flatten(state0)
    keys = jax.random.split(jax.random.PRNGKey(0), len(leaves))
    v0 = jax.tree.unflatten(tdef, [jax.random.normal(k, l.shape, dtype) for k, l in zip(keys, leaves)])
    v0 = jax.tree.map(lambda a: a / tree_norm(v0), v0)
    rho0, v0 = spectral_radius(field0.rates, state0, jnp.asarray(0.0, dtype), v0, opts.n_power_init)
    # Error control on everything but the observer (spec section 7), never
    # tighter than the dtype resolves (float32: 50 eps ≈ 6e-6).
    eps = float(jnp.finfo(dtype).eps)
    atol, rtol = max(opts.atol, 50 * eps), max(opts.rtol, 50 * eps)
    # A located step never shorter than t resolves (float32 at t = 20 s: 16 eps t ≈ 4e-5).
    h_floor = 16 * eps * horizon
    switched_graph = isinstance(params.graph, SwitchingGraph)
    gain0 = field0.switching_gain(state0) if located else None

    def stepper(field):
        if not located:
            def step(y, t, h, pending):
                y1, e, aux = dp5_step(field.rates, y, t, h, field.unroll)
                return y1, e, aux, h, pending
            return step
        gain = field.switching_gain(state0) if switched_graph else gain0  # ∂σ̈/∂sgn depends on the graph only
        return lambda y, t, h, mode: located_dp5_step(field.rates, field.switching_alone, gain, y, t, h, mode,
                                                      max(opts.h_switch_min, h_floor), h_floor, field.unroll)

    def fresh_mode(field, y, t):
        # Where some v̄ is exactly 0, hold the sign it moves towards: that of σ̇ (which does not
        # depend on the signs), or where σ̇ = 0 too, of σ̈ with sgn(0) = 0 (Simulation 1 (b), agent 4).
        s0, s1, s2 = field.switching_alone(y, t, None)
        towards = lambda a, b, c: jnp.where(a == 0, jnp.where(b != 0, jnp.sign(b), jnp.sign(c)), jnp.nan)
        return jax.tree.map(towards, s0, s1, s2), jax.tree.map(lambda a: jnp.zeros(a.shape, bool), s0)

    pending0 = fresh_mode(field0, state0, jnp.asarray(0.0, dtype)) if located else jnp.zeros((), dtype)

    def err_norm(y, y1, e):
        skip = field0.error_part
        scale = lambda a, b, d: jnp.max(jnp.abs(d) / (atol + rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))), initial=0.0)
        ratios = jax.tree.map(scale, skip(y), skip(y1), skip(e))
        return jnp.max(jnp.stack(jax.tree.leaves(ratios)))

    def interval(carry, k):
        y, pending, v, rho, h_err, mw, pt, st, acc, rej, min_h, stalled = carry
        t_end = (k + 1) * jnp.asarray(save_every, dtype)
        t_start = k * jnp.asarray(save_every, dtype)
        p, field = fields(0.5 * (t_start + t_end))
        f, step = field.rates, stepper(field)
        if switched_graph and located:  # a new graph moves every v̄: its pending and sliding signs start afresh
            times = params.graph.times
            new = jnp.any((times > t_start - 0.5 * save_every) & (times <= t_start + 0.5 * save_every))
            pending = jax.tree.map(lambda a, b: jnp.where(new, a, b), fresh_mode(field, y, t_start), pending)

        def cond(s):
            return (s[1] < t_end) & ~s[-1]

        def body(s):
            y, t, pending, v, rho, h_err, mw, pt, st, acc, rej, min_h, count, stop = s
            remaining = t_end - t
            h_free = jnp.minimum(jnp.minimum(opts.h_max, opts.safety * c / rho), h_err)
            h_free = jnp.where(jnp.isfinite(h_free), h_free, 0.0)
            # Land exactly on the save time; never leave a sliver behind.
            # A remainder below `sliver` is rounding, not a step (float32 at
            # t ≈ 20 s: ~4e-5); never stretch a step by more than a tenth for it.
            sliver = jnp.minimum(1e-6 * save_every + 16 * eps * t_end, 0.1 * h_free)
            snap = h_free >= remaining - sliver
            h_plan = jnp.where(snap, remaining, h_free)
            y1, e, aux, h, pending1 = step(y, t, h_plan, pending)
            cut = h < h_plan  # shortened to end at a switch
            rho1, v1 = spectral_radius(f, y1, t + h, v, opts.n_power)
            err = err_norm(y, y1, e)
            finite = tree_finite(y1) & jnp.isfinite(rho1) & jnp.isfinite(err)
            accept = finite & (rho1 * h <= c) & (err <= 1.0)
            fac = jnp.clip(0.9 * jnp.where(err > 0, err, 1e-10) ** -0.2, 0.2, 5.0)
            # A snapped or cut (shortened) step says nothing about the step to come.
            h_err = jnp.where(finite, jnp.where((snap | cut) & accept, jnp.maximum(h_err, h * fac), h * fac), h * 0.25)
            t1 = jnp.where(snap & ~cut, t_end, t + h)
            no_progress = accept & (t1 <= t)  # h below the resolution of t
            y = jax.tree.map(lambda a, b: jnp.where(accept, a, b), y1, y)
            pending = jax.tree.map(lambda a, b: jnp.where(accept, a, b), pending1, pending)
            v = jax.tree.map(lambda a, b: jnp.where(finite, a, b), v1, v)
            rho = jnp.where(accept | ~finite, jnp.where(finite, rho1, 4 * rho), jnp.maximum(rho1, rho))
            mw = jnp.fmin(mw, aux.w)
            pt = jnp.fmax(pt, _peak(aux))
            st = st + jnp.where(accept, h, 0.0) * _saturated(aux, p.tau_max)
            min_h = jnp.where(accept & ~snap & ~cut, jnp.minimum(min_h, h), min_h)
            count = count + 1
            stop = (h_free < opts.h_min) | (count >= opts.max_steps) | no_progress
            return (y, jnp.where(accept, t1, t), pending, v, rho, h_err, mw, pt, st, acc + accept, rej + (~accept), min_h,
                    count, stop)

        s = (y, t_start, pending, v, rho, h_err, mw, pt, st, acc, rej, min_h, jnp.asarray(0), stalled)
        y, t, pending, v, rho, h_err, mw, pt, st, acc, rej, min_h, _, stop = jax.lax.while_loop(cond, body, s)
        y = jax.tree.map(lambda a, b: jnp.where(stop, a, b), _nan_like(y), y)
        stalled = stalled | stop
        return (y, pending, v, rho, h_err, mw, pt, st, acc, rej, min_h, stalled), save(p, y, t_end)

    w_shape = field0.agent_shape(state0)
    init = (state0, pending0, v0, rho0, jnp.asarray(opts.h_max, dtype), jnp.full(w_shape, jnp.inf, dtype), jnp.zeros(w_shape, dtype),
            jnp.zeros(w_shape, dtype), jnp.asarray(0),
            jnp.asarray(0), jnp.asarray(jnp.inf, dtype), jnp.asarray(False))
    (y, _, _, _, _, mw, pt, st, acc, rej, min_h, stalled), out = jax.lax.scan(interval, init, jnp.arange(n_int, dtype=dtype))
    saved = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, out)
    return y, (mw, pt, st), saved, (acc, rej, min_h, stalled)


@functools.partial(jax.jit, static_argnames=("horizon", "save_every", "integrator", "save"))
def simulate(params: Params, state0: State, horizon: float, *, save_every: float = 0.01,
             integrator: RK4 | Adaptive = Adaptive(), save: Callable = default_save) -> Solution:
    """Jitted :func:`rollout`. One compilation serves every graph, gain and
    initial state of the same shapes."""
    return rollout(params, state0, horizon, save_every=save_every, integrator=integrator, save=save)
