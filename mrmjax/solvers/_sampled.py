"""Sampled-data execution (spec section 10): the laws run as a digital
controller on a network, the plant continuously in between.

At each sample ``t_k = k T_s`` every agent reads its sensors (noisy,
quantized), takes the latest message it has received from each neighbour,
evaluates the same right-hand sides as the continuous field at those values
(:meth:`mrmjax.network._system.StateField.rates` with :class:`~mrmjax.network._system.Readings`),
advances its law's state by the law's sampled update (forward Euler over
``T_s`` by default: :meth:`mrmjax.laws.Law.sampled_update`) and holds ``τ``
until ``t_{k+1}``; the plant (1) integrates with fixed RK4 sub-steps in
between. Messages travel through a ring buffer in the scan's carry
(:class:`Comms`). The rollout knows no robot or law: it asks the field
(:func:`mrmjax.solvers._field.system_for`) for the rates and
:func:`mrmjax.network._system.messages` for what is broadcast, so every law runs
sampled, delayed and lossy alike.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax.solvers._field import system_for
from mrmjax.solvers._integrate import rk4_step
from mrmjax.network._system import (Aux, Params, Readings, State, forward_dynamics, leader_order, measure, messages,
                                    records, saturate)
from mrmjax.laws import CONTROLLERS, Law, LawError, resolve
from mrmjax.robots.team import per_agent

#: The sensed signals' noise keys: ``key: (the law's name of the signal in
#: :attr:`mrmjax.laws.Law.reads`, how messages print it)``.
SIGNALS = {"noise_q": ("q", "q"), "noise_dq": ("qd", "q̇"), "noise_X": ("X", "X"), "noise_dX": ("Xd", "Ẋ"),
           "quantization_q": ("q", "q")}
FILTER_UPDATES = ("euler", "exact")


class SamplingError(ValueError):
    """Sampled-execution settings that cannot be run as given."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sampling:
    """How the laws run as a digital controller (spec section 10).

    Array leaves (``grad``/``vmap`` reach them; None: absent, no draws):
      noise_q, noise_dq, noise_X, noise_dX: standard deviations of the
        zero-mean Gaussian noise added to the sensed ``q, q̇, X, Ẋ``.
      quantization_q: encoder step ``Δ``: ``q ← Δ round(q / Δ)`` after the noise.
      key: ``jax.random.PRNGKey(seed)``; each draw folds in the sample, the
        agent and the signal.
      delay: (N, N) int32, ``delay[i, j]`` samples from ``j``'s broadcast to
        its arrival at ``i``.
      loss: (N, N), the probability that a message from ``j`` never reaches ``i``.
      leader_delay: (N,) int32, samples from the leader to each agent: agent
        ``i`` uses ``X0, Ẋ0`` of ``t_{k − d_i}`` (of t = 0 before that).
      ticks_per_sample: () int32 ``m ≥ 1``, or None: the controller samples
        every ``m`` ticks of ``period``, ``T_s = m · period`` (a value per
        scenario under ``vmap``, so one compiled program serves many control
        periods; a sweep's drawn periods); the plant takes ``substeps`` per
        tick, the controller is evaluated at every tick and its update kept at
        the sample ticks only; delays and the draws count samples. None: every
        tick is a sample.
    Static:
      period: ``T_s`` (s), or the tick with ``ticks_per_sample``; substeps: plant
      RK4 sub-steps per sample (per tick);
      filter_update: ``"euler"`` or ``"exact"`` (the filters ``z, W`` of (43)
      advanced by their exact step with the input held); buffer: the ring's
      length, above every delay.
    """

    key: jax.Array
    noise_q: Any = None
    noise_dq: Any = None
    noise_X: Any = None
    noise_dX: Any = None
    quantization_q: Any = None
    delay: Any = None
    loss: Any = None
    leader_delay: Any = None
    ticks_per_sample: Any = None
    period: float = dataclasses.field(default=1e-3, metadata=dict(static=True))
    substeps: int = dataclasses.field(default=4, metadata=dict(static=True))
    filter_update: str = dataclasses.field(default="euler", metadata=dict(static=True))
    buffer: int = dataclasses.field(default=1, metadata=dict(static=True))

    def replace(self, **kw) -> "Sampling":
        return dataclasses.replace(self, **kw)

    def sample_period(self, dtype) -> jax.Array:
        """``T_s``: ``period``, or ``ticks_per_sample · period``."""
        period = jnp.asarray(self.period, dtype)
        return period if self.ticks_per_sample is None else jnp.asarray(self.ticks_per_sample).astype(dtype) * period


def _per_edge(value, n: int, name: str, *, integer: bool, seed: int = 0) -> np.ndarray:
    if isinstance(value, (list, tuple)) and len(value) == 2 and not any(isinstance(v, (list, tuple)) for v in value):
        return _drawn(value, n, name, integer=integer, seed=seed)
    arr = np.asarray(value, dtype=np.float64) if not isinstance(value, str) else None
    if arr is None or arr.shape not in ((), (n, n)):
        raise SamplingError(f"implementation.{name} must be a number or an N×N matrix ({n}×{n}: row i, column j is the "
                            f"edge i ← j), got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise SamplingError(f"implementation.{name} must be finite, got {value!r}")
    arr = np.broadcast_to(arr, (n, n)).copy()
    if integer:
        if np.any(arr != np.round(arr)) or np.any(arr < 0):
            bad = np.argwhere((arr != np.round(arr)) | (arr < 0))[0]
            raise SamplingError(f"implementation.{name} counts whole samples ≥ 0; entry [{bad[0] + 1}, {bad[1] + 1}] "
                                f"(1-based) is {arr[tuple(bad)]:g}: round it (a delay of s seconds is "
                                "s / control_period samples)")
    elif np.any((arr < 0) | (arr > 1)):
        bad = np.argwhere((arr < 0) | (arr > 1))[0]
        raise SamplingError(f"implementation.{name} is a probability in [0, 1]; entry [{bad[0] + 1}, {bad[1] + 1}] "
                            f"(1-based) is {arr[tuple(bad)]:g}")
    return arr


def _drawn(bounds, n: int, name: str, *, integer: bool, seed: int) -> np.ndarray:
    """``[low, high]``: one value per ordered pair ``i ≠ j``, drawn once from
    ``seed`` (NumPy, when the settings are built): a whole number of samples
    uniform on ``low..high``, or a probability uniform on ``[low, high]``."""
    low, high = bounds
    kind = "whole numbers of samples ≥ 0" if integer else "probabilities in [0, 1]"
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in bounds)
    if not ok or low > high or low < 0 or (integer and (low != round(low) or high != round(high))) or (
            not integer and high > 1):
        raise SamplingError(f"implementation.{name} = {list(bounds)!r}: [low, high] draws one value per edge, "
                            f"low ≤ high, both {kind}")
    rng = np.random.default_rng([seed, 1 if integer else 2])
    draw = rng.integers(round(low), round(high) + 1, (n, n)) if integer else rng.uniform(low, high, (n, n))
    return np.where(np.eye(n, dtype=bool), 0, draw).astype(np.float64)


def sampling(n_agents: int, controller: str | Law, control_period: float, *, substeps: int = 4,
             filter_update: str = "euler", noise_q=None, noise_dq=None, noise_X=None, noise_dX=None,
             quantization_q=None, seed: int = 0, delay=None, loss=None, leader_delay=None,
             dtype=jnp.float64) -> Sampling:
    """A validated :class:`Sampling` (the ``[implementation]`` keys of the same
    names; docs/implementation.md). Raises :class:`SamplingError` naming the
    key: a period that is not > 0, sub-steps not a positive integer, an
    unknown filter update or one on a controller without filters, negative
    noise, noise on a signal the controller does not read, a delay that is
    not a whole number of samples ≥ 0, a loss outside [0, 1]. ``delay`` and
    ``loss``: a number, an N×N matrix (row ``i``, column ``j``: ``i ← j``),
    or ``[low, high]``, one value per edge drawn once from ``seed``.
    ``controller``: the law (or a scenario's name for it, :func:`mrmjax.laws.resolve`)."""
    if not (isinstance(control_period, (int, float)) and not isinstance(control_period, bool)
            and math.isfinite(control_period) and control_period > 0):
        raise SamplingError(f"implementation.control_period = {control_period!r} must be a number of seconds > 0 "
                            "(omit it for the continuous model)")
    try:
        law = resolve(controller)
    except LawError as err:
        raise SamplingError(str(err)) from None
    if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
        raise SamplingError(f"implementation.substeps = {substeps!r} must be an integer ≥ 1 (plant RK4 sub-steps "
                            "per sample)")
    if filter_update not in FILTER_UPDATES:
        raise SamplingError(f"implementation.filter_update = {filter_update!r}; use 'euler' (default) or 'exact'")
    if filter_update == "exact" and not law.exact_filters:
        with_filters = ", ".join(k for k in CONTROLLERS if resolve(k).exact_filters)
        raise SamplingError(f"implementation.filter_update = 'exact' applies to controller {with_filters} (a law "
                            f"with linear filters), not {law.name}; drop it")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise SamplingError(f"implementation.seed = {seed!r} must be an integer in [0, 2^32)")
    as_ = lambda x: jnp.asarray(x, dtype)
    noise = {}
    for name, value in (("noise_q", noise_q), ("noise_dq", noise_dq), ("noise_X", noise_X), ("noise_dX", noise_dX),
                        ("quantization_q", quantization_q)):
        if value is None:
            noise[name] = None
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise SamplingError(f"implementation.{name} = {value!r} must be a number ≥ 0 "
                                f"({'an encoder step in rad' if name == 'quantization_q' else 'a standard deviation'})")
        signal, shown = SIGNALS[name]
        if signal not in law.reads:
            reads = ", ".join(SIGNALS[f"noise_{k}"][1] for k in ("q", "dq", "X", "dX") if SIGNALS[f"noise_{k}"][0]
                              in law.reads)
            what = f"it reads {reads}" if reads else f"the {law.name} alone reads no sensor"
            raise SamplingError(f"implementation.{name}: controller {law.name} does not read {shown} ({what}); "
                                "drop the key")
        noise[name] = as_(value)
    d = None if delay is None else _per_edge(delay, n_agents, "delay", integer=True, seed=seed)
    d0 = None
    if leader_delay is not None:
        d0 = np.asarray(leader_delay, dtype=np.float64) if not isinstance(leader_delay, str) else np.zeros(0)
        if d0.shape not in ((), (n_agents,)) or not np.all(np.isfinite(d0)) or np.any(d0 < 0) or np.any(d0 != np.round(d0)):
            raise SamplingError(f"implementation.leader_delay = {leader_delay!r} must be a whole number of samples ≥ 0, "
                                f"or one per agent ({n_agents})")
        d0 = jnp.asarray(np.broadcast_to(d0, (n_agents,)), jnp.int32)
    p = None if loss is None else _per_edge(loss, n_agents, "loss", integer=False, seed=seed)
    return Sampling(key=jax.random.PRNGKey(seed), **noise, delay=None if d is None else jnp.asarray(d, jnp.int32),
                    loss=None if p is None else as_(p), leader_delay=d0, period=float(control_period), substeps=substeps,
                    filter_update=filter_update, buffer=1 if d is None else int(d.max()) + 1)


# -- one sample ------------------------------------------------------------------------
NOISES = ("noise_q", "noise_dq", "noise_X", "noise_dX")


def random_draws(smp: Sampling, k, n: int, sizes, dtype) -> tuple[jax.Array, jax.Array] | None:
    """Every random number of sample ``k``, or None where nothing is random:
    ``(u, z)``, ``u`` (N, N) uniform on [0, 1) (row ``i``: agent ``i``'s
    incoming messages), ``z`` (N, Σ sizes) standard normal (the sensed
    signals of :data:`NOISES`, ``sizes`` per agent, in that order; cut after
    the last signal that is set). Agent ``i`` draws one uniform vector from
    ``fold_in(fold_in(key, k), i)``: the losses first, then the sensors,
    whatever is set (one signal's draws do not depend on another's
    settings); normals by ``√2 erfinv(2u − 1)``. Only the vector's prefix up
    to the last signal set is drawn: with JAX's partitionable threefry (its
    default) each number comes from its own counter, so the prefix holds the
    numbers of the whole vector (a loss alone draws N numbers, not N + Σ sizes)."""
    set_ = [getattr(smp, name) is not None for name in NOISES]
    if smp.loss is None and not any(set_):
        return None
    last = max((j + 1 for j, on in enumerate(set_) if on), default=0)
    if not getattr(jax.config, "jax_threefry_partitionable", False):  # then a prefix is not the vector's start
        last = len(NOISES)
    ks = jax.random.fold_in(smp.key, k)
    keys = jax.vmap(lambda i: jax.random.fold_in(ks, i))(jnp.arange(n))
    u = jax.vmap(lambda kk: jax.random.uniform(kk, (n + sum(sizes[:last]),), dtype))(keys)
    lo = jnp.nextafter(jnp.asarray(-1.0, dtype), jnp.asarray(0.0, dtype))
    z = jnp.sqrt(jnp.asarray(2.0, dtype)) * jax.scipy.special.erfinv(jnp.maximum(2 * u[:, n:] - 1, lo))
    return u[:, :n], z


def sensor_noise(smp: Sampling, z, shapes: dict) -> dict:
    """The noise added at a sample, ``{name: (N,) + shape}`` for each
    ``noise_*`` that is set: its standard deviation times its slice of the
    standard normals ``z`` of :func:`random_draws` (reparameterised: ``grad``
    reaches the deviation); ``shapes`` per agent, each of :data:`NOISES`."""
    out, start, n = {}, 0, z.shape[0]
    for name in NOISES:
        size = math.prod(shapes[name])
        if getattr(smp, name) is not None:
            out[name] = getattr(smp, name) * z[:, start:start + size].reshape((n,) + tuple(shapes[name]))
        start += size
    return out


def sense(params: Params, state: State, k, draws="draw") -> tuple[State, jax.Array, jax.Array]:
    """What the agents read at sample ``k``: ``(state with the sensed q, q̇,
    sensed X, sensed Ẋ)``. ``X = FK(q) + base`` and ``Ẋ = J(q) q̇`` from the
    TRUE state, each with its own noise (a task-space sensor apart from the
    encoders); ``q`` gets its noise, then the encoder quantization.
    ``draws``: sample ``k``'s :func:`random_draws` if already drawn."""
    smp = params.sampling
    x, xdot = measure(params, state)
    q, qd = state.q, state.qd
    shapes = dict(zip(NOISES, (q.shape[1:], qd.shape[1:], x.shape[1:], xdot.shape[1:])))
    if isinstance(draws, str):
        draws = random_draws(smp, k, q.shape[0], [math.prod(shapes[name]) for name in NOISES], q.dtype)
    noise = {} if draws is None else sensor_noise(smp, draws[1], shapes)
    q = q + noise["noise_q"] if "noise_q" in noise else q
    qd = qd + noise["noise_dq"] if "noise_dq" in noise else qd
    x = x + noise["noise_X"] if "noise_X" in noise else x
    xdot = xdot + noise["noise_dX"] if "noise_dX" in noise else xdot
    if smp.quantization_q is not None:
        step = smp.quantization_q
        safe = jnp.where(step > 0, step, 1.0)
        q = jnp.where(step > 0, safe * jnp.round(q / safe), q)
    return state.replace(q=q, qd=qd), x, xdot


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Comms:
    """The network's memory, per message name (:func:`mrmjax.network._system.messages`):
    ``sent`` (L, N, n) the messages broadcast at the last L samples (sample
    ``k`` in slot ``k mod L``), ``last`` (N, N, n) with ``last[i, j]`` the
    copy of ``j``'s message that ``i`` last received."""

    sent: dict
    last: dict


def initial_comms(smp: Sampling, msgs: dict) -> Comms:
    """Before any message arrives a receiver holds the value at t = 0 (spec
    section 10): every slot and every copy is sample 0's message."""
    if not msgs:  # a law that broadcasts nothing (an informed one without consensus)
        return Comms({}, {})
    n = next(iter(msgs.values())).shape[0]
    sent = {k: jnp.broadcast_to(m, (smp.buffer,) + m.shape) for k, m in msgs.items()}
    last = {k: jnp.broadcast_to(m[None], (n,) + m.shape) for k, m in msgs.items()}
    return Comms(sent, last)


def communicate(smp: Sampling, graph, comms: Comms, msgs: dict, k, u=None) -> tuple[Comms, dict]:
    """Sample ``k``'s messages sent, those due delivered: ``(comms, heard)``.

    The message ``j`` sent at sample ``k − delay[i, j]`` reaches ``i`` at
    ``k`` unless lost: ``u[i, j] < loss[i, j]`` (``u`` (N, N) uniform on
    [0, 1), needed with a loss, :func:`random_draws`); ``i`` keeps its last
    copy otherwise. ``heard[name]`` (N, n) is ``Σ_j A_ij last[i, j]`` over
    the graph in force."""
    n, length = graph.adjacency.shape[-1], smp.buffer
    slot = jnp.remainder(k, length)
    sent = {name: jax.lax.dynamic_update_index_in_dim(buf, msgs[name], slot, 0) for name, buf in comms.sent.items()}
    if smp.loss is not None:
        arrived = u >= smp.loss
    last, heard = {}, {}
    for name, buf in sent.items():
        if smp.delay is None:
            due = jnp.broadcast_to(msgs[name][None], (n,) + msgs[name].shape)
        else:
            src = jnp.remainder(k - smp.delay, length)  # (N, N): the slot of the message due on edge i ← j
            due = buf[src, jnp.arange(n)[None, :]]
        last[name] = due if smp.loss is None else jnp.where(arrived[..., None], due, comms.last[name])
        heard[name] = jnp.einsum("ij,ijn->in", graph.adjacency, last[name])
    return Comms(sent, last), heard


def controller_update(params: Params, state: State, comms: Comms, k, t):
    """One sample of every agent's controller: ``(state, comms, aux)`` with
    the controller states advanced to ``t_{k+1}`` and ``aux.tau`` the
    commanded torque to hold. ``k`` counts samples, ``t`` is ``t_k``;
    ``params`` carries the graph in force."""
    smp = params.sampling
    x_dim = params.base.shape[-1]
    n, n_q = state.q.shape
    draws = random_draws(smp, k, n, (n_q, n_q, x_dim, x_dim), state.q.dtype)
    sensed, x, xdot = sense(params, state, k, draws)
    comms, heard = communicate(smp, params.graph, comms, messages(params, sensed, x, xdot), k,
                               None if draws is None else draws[0])
    leader = None
    if smp.leader_delay is not None:  # each agent's X0, Ẋ0 as sent at t_{k − d_i}
        sent_at = jnp.maximum(k - smp.leader_delay, 0).astype(state.q.dtype) * smp.sample_period(state.q.dtype)
        order = leader_order(params.law)  # what the law's evaluation takes of the leader
        lead = jax.vmap(lambda t_: params.leader.derivatives(t_, order))(sent_at)
        leader = tuple(lead[:, i] for i in range(order + 1))
    rates, aux = system_for(params).state.rates(sensed, t, None, Readings(x, xdot, heard, leader))
    h = smp.sample_period(state.q.dtype)
    new = params.law.sampled_update(params.gains, state.law, rates.law, h, smp.filter_update == "exact")
    return state.replace(law=new), comms, aux


def plant_steps(params: Params, q, qd, tau_applied, h, n: int):
    """The plant (1), TRUE parameters, ``tau_applied`` held: ``n`` RK4
    sub-steps of ``h``."""
    def f(y, t):
        return (y[1], per_agent(params.robot, forward_dynamics, y[0], y[1], tau_applied, params.a_d)), None

    def sub(y, _):
        return rk4_step(f, y, jnp.zeros((), h.dtype), h)[0], None

    return sub((q, qd), None)[0] if n == 1 else jax.lax.scan(sub, (q, qd), None, length=n)[0]


# -- the rollout -------------------------------------------------------------------------
def grid(horizon: float, save_every: float, period: float, substeps: int) -> tuple[int, int, int]:
    """``(samples, samples per save, saves per sample)``: the horizon a whole
    number of periods, a save every whole number of periods or a whole
    fraction of one (a whole number of sub-steps); else :class:`SamplingError`."""
    whole = lambda x: abs(x - round(x)) <= 1e-9 * max(1.0, abs(x)) and round(x) >= 1
    if not whole(horizon / period):
        raise SamplingError(f"horizon = {horizon} must be a whole multiple of implementation.control_period = {period}")
    if save_every >= period * (1 - 1e-9):
        if not whole(save_every / period):
            raise SamplingError(f"save_every = {save_every} must be a whole multiple of implementation.control_period "
                                f"= {period} (or a whole fraction of it)")
        return round(horizon / period), round(save_every / period), 1
    r = period / save_every
    if not whole(r) or substeps % round(r):
        raise SamplingError(f"save_every = {save_every} below implementation.control_period = {period} must divide "
                            f"it into a whole number of saves, each a whole number of the {substeps} sub-steps "
                            "(implementation.substeps)")
    return round(horizon / period), 1, round(r)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Held:
    """The fixed-step driver's state of a sampled controller at a chunk
    boundary ``t``: ``state`` (the plant at ``t``, the law's state as the last
    sample left it), the network's memory ``comms``, the chunk counter
    ``j``, and what the last sample computed: the torque ``tau`` held (and
    its ``w``) and the law's state after its update, ``pending``, taken at
    the start of the next chunk (a record at a sample time holds the state
    before that sample's update and the torque it commands, spec section 10)."""

    state: State
    comms: Comms
    j: jax.Array
    tau: jax.Array
    w: jax.Array
    pending: Any


@dataclasses.dataclass(frozen=True)
class SampledField:
    """Sampled-data execution as a field of the one fixed-step driver
    (:func:`mrmjax.solvers._rollout._fixed_steps`): a wrapper around the
    network's field, whose ``step`` is one chunk of a control period (the
    whole period, or ``1/per_sample`` of it where saves fall inside it):
    the held torque drives the plant's RK4 sub-steps; at a sample tick the
    controller of every agent runs (:func:`controller_update`) on what it
    senses and hears, over the graph in force at the sample. With
    ``ticks_per_sample`` the controller samples every ``m`` ticks of
    ``period``, its update kept at the sample ticks only."""

    params: Params
    per_sample: int = 1

    def _sample_tick(self, j):
        """``(is a sample tick, the sample's index)`` of chunk boundary ``j``."""
        smp = self.params.sampling
        tick = j // self.per_sample
        at_tick = j % self.per_sample == 0
        if smp.ticks_per_sample is None:
            return at_tick, tick
        m = smp.ticks_per_sample
        return at_tick & (tick % m == 0), tick // m

    def _always(self) -> bool:
        """Whether every chunk boundary is a sample (static: no selection needed)."""
        return self.per_sample == 1 and self.params.sampling.ticks_per_sample is None

    def _sample(self, held: Held) -> Held:
        """The controller at chunk boundary ``held.j`` where it is a sample
        tick: the torque to hold, and the law's state after the update
        (pending, committed at the start of the next chunk)."""
        smp = self.params.sampling
        dtype = held.state.q.dtype
        at, k = self._sample_tick(held.j)
        t = (held.j // self.per_sample).astype(dtype) * jnp.asarray(smp.period, dtype)
        p = self.params.replace(graph=self.params.graph.active(t))  # the graph in force at the sample
        new, comms, aux = controller_update(p, held.state, held.comms, k.astype(jnp.int32), t)
        out = dataclasses.replace(held, comms=comms, tau=aux.tau, w=aux.w, pending=new.law)
        if self._always():
            return out
        return jax.tree.map(lambda a, b: jnp.where(at, a, b), out, held)

    def start(self, state0: State) -> Held:
        """The driver's state at ``t = 0``: sample 0 computed."""
        smp, dtype = self.params.sampling, state0.q.dtype
        p0 = self.params.replace(graph=self.params.graph.active(jnp.asarray(0.0, dtype)))
        s0, x0, xd0 = sense(p0, state0, jnp.asarray(0, jnp.int32))
        comms0 = initial_comms(smp, messages(p0, s0, x0, xd0))
        w = jnp.full(state0.q.shape[:-1], jnp.inf, dtype)
        held = Held(state=state0, comms=comms0, j=jnp.asarray(0, jnp.int32), tau=jnp.zeros_like(state0.q), w=w,
                    pending=state0.law)
        return self._sample(held)

    def to_y(self, state):
        return self.start(state)

    def to_state(self, y, like):
        return y.state

    def agent_shape(self, y):
        return y.state.q.shape[:-1]

    def step(self, held: Held, t, h):
        """One chunk: the pending update taken at a sample tick, the plant
        driven by the held torque, then the controller at the chunk's end.
        ``aux``: the torque and ``w`` held over the chunk (the health
        statistics of the driver)."""
        p, smp = self.params, self.params.sampling
        at, _ = self._sample_tick(held.j)
        law = held.pending if self._always() else jax.tree.map(lambda a, b: jnp.where(at, a, b), held.pending,
                                                               held.state.law)
        state = held.state.replace(law=law)
        if p.law.drives:
            dtype = state.q.dtype
            sub = jnp.asarray(smp.period / smp.substeps, dtype)
            q, qd = plant_steps(p, state.q, state.qd, saturate(held.tau, p.tau_max), sub,
                                smp.substeps // self.per_sample)
            state = state.replace(q=q, qd=qd)
        aux = Aux(tau=held.tau, w=held.w)
        after = dataclasses.replace(held, state=state, j=held.j + 1)
        return self._sample(after), aux


def record_of(save: Callable | None) -> Callable:
    """``record(params, state, t, tau)`` of a rollout's ``save``: None, the
    network's records with the torque held; a save with a ``tau`` parameter
    gets the torque held; any other, its own."""
    if save is None:
        return records
    if "tau" in inspect.signature(save).parameters:
        return lambda p, s, t, tau: save(p, s, t, tau=tau)
    return lambda p, s, t, tau: save(p, s, t)


def check_sizes(smp: Sampling, n: int) -> None:
    for name in ("delay", "loss"):
        value = getattr(smp, name)
        if value is not None and jnp.shape(value) != (n, n):
            raise SamplingError(f"Params.sampling.{name} has shape {jnp.shape(value)} for a team of {n}: give an "
                                f"{n}×{n} matrix (mrmjax.sampling({n}, ...) builds it)")
