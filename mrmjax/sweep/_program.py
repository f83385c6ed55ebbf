"""The compiled sweep program: draws in, per-scenario summaries out.

One program per (team size, horizon, controller): the graph, gains, bodies and
initial state are array leaves of the :class:`~mrmjax.sweep._sample.Draw`
batch, so every chunk of every topology reuses it. The batch axis is sharded
over every device with a one-axis :class:`jax.sharding.Mesh` (on a CPU that is
one device, using one core, unless ``mrmjax sweep --cpu-devices N`` splits
it).

Every device runs ``device_batch`` scenarios per call, whatever the chunk size
or device count, through the SAME one-device program: it is lowered for each
device (the HLO is identical; only the device assignment differs) and compiled
for each in parallel threads (XLA binds an executable to its device), and each
device's shard of the batch, placed by a :class:`~jax.sharding.NamedSharding`,
is dispatched to its own executable asynchronously, so the devices run at
once. Results are therefore bit-identical on any device count, chunking,
interruption or resume. (A single
SPMD program over the mesh, by GSPMD, ``shard_map`` or ``pmap``, is compiled
through other XLA passes than a one-device program and differs in the last
bits of a few results: measured, up to 2.3e-12 absolute in ``effort``.)
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

from mrmjax import (RK4, Graph, Params, SwitchingGraph, default_save, evaluate, initial_state, lambda_min_h, measure,
                    rk4_segments, rollout, rollout_batch)
from mrmjax.laws import Gains, resolve
from mrmjax.sweep._config import SweepSpec
from mrmjax.sweep._implementation import sampling_of
from mrmjax.sweep._sample import Draw

#: Per-scenario scalar summaries the program returns (besides the draw itself).
#: ``e_i(t) = ‖X_i − X0‖`` on the save grid, "worst" = max over agents:
#: ``final_error`` worst at the horizon (``mean_final_error`` the agents' mean);
#: ``peak_error`` worst over time; ``settling_time`` the first save time after
#: which the worst error stays ≤ ``settle_threshold`` (inf: not settled by the
#: horizon; NaN: non-finite run); ``ise`` ∫ Σ_i e_i² dt and ``effort``
#: ∫ Σ_i ‖τ_i‖² dt (trapezoid on the save grid); ``peak_torque`` max |τ| at any
#: step start (``Health.peak_torque``), ``peak_torque_after_1s`` on the save grid
#: after 1 s; ``min_w`` min |det Ĵ| over agents and step starts;
#: ``damping_active``, ``nonfinite`` health flags; ``diverged`` finite but the
#: final worst error above ``diverged_error``; ``observer_error`` max_i
#: ‖v̂_i − Ẋ0‖ at the horizon; ``ahat_k_error``, ``ahat_d_error`` the largest
#: final relative estimate error (each NaN for a law without that estimate);
#: ``lambda_min_h`` λmin(H) (with
#: ``graph.sequence``, the smallest over the sequence's graphs); ``n_leader``
#: leader-connected agents, ``n_edges`` follower edges (the first graph's).
SUMMARY_FIELDS = (
    "final_error", "mean_final_error", "peak_error", "settling_time", "ise", "effort", "peak_torque",
    "peak_torque_after_1s", "min_w", "damping_active", "nonfinite", "diverged", "observer_error",
    "ahat_k_error", "ahat_d_error", "lambda_min_h", "n_leader", "n_edges",
)


def tracking_save(params: Params, state, t: jax.Array, tau=None) -> dict:
    """What a sweep records per sample: each agent's tracking error
    ``‖X_i − X0‖``, ``‖τ_i‖²`` and ``max_j |τ_ij|`` (3 N numbers); ``tau``
    the field's at ``state``, or, from a sampled rollout, the torque held."""
    x, _ = measure(params, state)
    x0 = params.leader.derivatives(t, 0)[0]
    if tau is None:
        tau = evaluate(params, state, t)[1].tau
    return dict(err=jnp.linalg.norm(x - x0, axis=-1), tau2=jnp.sum(tau**2, -1),
                tau_max=jnp.max(jnp.abs(tau), -1))


def integrator(spec: SweepSpec) -> RK4:
    it = spec["integrator"]
    return RK4(dt=it["dt"], schedule=tuple((float(t), float(h)) for t, h in it["schedule"]),
               locate_switches=bool(it.get("locate_switches", False)))


def steps_per_scenario(spec: SweepSpec) -> int:
    """RK4 steps one rollout takes (for agent-steps/s); with
    ``[implementation]``, the plant's sub-steps."""
    if spec.sampled:
        return round(spec["horizon"] / spec.implementation["plant_step"])
    return sum(n_seg * n_sub for n_seg, n_sub, _ in rk4_segments(integrator(spec), spec["horizon"], spec["save_every"]))


def _trapezoid(y: jax.Array, t: jax.Array) -> jax.Array:
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * jnp.diff(t))


def params_of(spec: SweepSpec, d: Draw) -> Params:
    """The :class:`mrmjax.Params` of one drawn scenario: the spec's robot and
    leader (whatever the sweep file describes), the drawn team, graph and gains."""
    sing = spec["singularity"]
    f = lambda x: jnp.asarray(x, jnp.float64)
    gains = Gains(**{k: f(v) for k, v in d.gains.items()})
    n = d.a_k.shape[0]
    robot, leader = spec.robot, jax.tree.map(jnp.asarray, spec.leader)  # NumPy leaves (a planar sweep's) to arrays
    sampling = None if not spec.sampled else sampling_of(spec.implementation, d.implementation, n)
    graph = Graph(d.adjacency, d.leader_access)
    if d.sequence:  # graph.sequence: the first graph, then the drawn ones at their switch times
        graph = SwitchingGraph(jnp.concatenate([d.adjacency[None], d.sequence["adjacency"]]),
                               jnp.concatenate([d.leader_access[None], d.sequence["leader_access"]]),
                               d.sequence["switch_times"])
    return Params(
        graph=graph, gains=gains, leader=leader,
        a_k=d.a_k, a_d=d.a_d, base=jnp.zeros((n, robot.n_x)), w0=f(sing["w0"]), mu0=f(sing["mu0"]),
        robot=robot, law=resolve(spec["controller"], observer=spec["observer"].get("name"),
                                        sign_eps=float(spec["observer"]["sign_eps"])), sampling=sampling)


def summarize_batch(spec: SweepSpec, ds: Draw) -> dict:
    """Roll a batch of scenarios (``ds``, leading axis) out and reduce each to
    :data:`SUMMARY_FIELDS` (pure): :func:`mrmjax.rollout_batch`, so the hot
    path runs with the batch minor."""
    params = jax.vmap(lambda d: params_of(spec, d))(ds)
    states = jax.vmap(lambda p, d: initial_state(p, d.q, d.qd, d.vhat, d.ahat_k, d.ahat_d))(params, ds)
    sols = rollout_batch(params, states, spec["horizon"], save_every=spec["save_every"], integrator=integrator(spec),
                         save=tracking_save, batch_params=True)
    return jax.vmap(lambda d, p, sol: _summary(spec, d, p, sol))(ds, params, sols)


def _lambda_min_h(graph) -> jax.Array:
    """λmin(H), the smallest over a sequence's graphs (those past the horizon too)."""
    if isinstance(graph, SwitchingGraph):
        return jnp.min(lambda_min_h(Graph(graph.adjacency, graph.leader_access)))
    return lambda_min_h(graph)


def _summary(spec: SweepSpec, d: Draw, params, sol) -> dict:
    """One scenario's :data:`SUMMARY_FIELDS` from its rollout."""
    ts, err = sol.ts, sol.ys["err"]
    worst = jnp.max(err, -1)
    thr = spec["settle_threshold"]
    above = worst > thr
    last_above = jnp.max(jnp.where(above, jnp.arange(ts.shape[0]), -1))
    settled = ~above[-1]
    nonfinite = sol.health.nonfinite | ~jnp.all(jnp.isfinite(worst))
    settle = jnp.where(settled, jnp.where(last_above >= 0, ts[jnp.minimum(last_above + 1, ts.shape[0] - 1)], 0.0),
                       jnp.inf)
    tau_max = jnp.max(sol.ys["tau_max"], -1)
    final = sol.final.fields  # a law of one's own may estimate none of v̂, â_k, â_d: NaN for what it lacks
    rel = lambda est, true: jnp.max(jnp.linalg.norm(est - true, axis=-1) / jnp.linalg.norm(true, axis=-1))
    nan = jnp.full((), jnp.nan, ts.dtype)
    xd_end = params.leader.derivatives(ts[-1], 1)[1]
    out = dict(
        final_error=worst[-1], mean_final_error=jnp.mean(err[-1]), peak_error=jnp.max(worst),
        settling_time=jnp.where(nonfinite, jnp.nan, settle),
        ise=_trapezoid(jnp.sum(err**2, -1), ts), effort=_trapezoid(jnp.sum(sol.ys["tau2"], -1), ts),
        peak_torque=jnp.max(sol.health.peak_torque), peak_torque_after_1s=jnp.max(jnp.where(ts >= 1.0, tau_max, -jnp.inf)),
        min_w=jnp.min(sol.health.min_w), damping_active=jnp.any(sol.health.damping_active), nonfinite=nonfinite,
        diverged=~nonfinite & (worst[-1] > spec["diverged_error"]),
        observer_error=jnp.max(jnp.linalg.norm(final["vhat"] - xd_end, axis=-1)) if "vhat" in final else nan,
        ahat_k_error=rel(final["ahat_k"], d.a_k) if "ahat_k" in final else nan,
        ahat_d_error=rel(final["ahat_d"], d.a_d) if "ahat_d" in final else nan,
        lambda_min_h=_lambda_min_h(params.graph), n_leader=jnp.sum(d.leader_access > 0),
        n_edges=jnp.sum(d.adjacency > 0) // 2)
    return out


def trajectory_one(spec: SweepSpec, d: Draw) -> dict:
    """One scenario's decimated trajectory: ``t`` and the fields of
    :func:`mrmjax.default_save` (``X0, Xd0, X, q, qd, tau, vhat, ahat_d,
    ahat_k``) every ``trajectories.every`` seconds, integrated as the
    summaries were (same save grid, same steps; one scenario at a time, so
    equal to the batched summaries' run to round-off, not bit for bit)."""
    params = params_of(spec, d)
    state0 = initial_state(params, d.q, d.qd, d.vhat, d.ahat_k, d.ahat_d)
    sol = rollout(params, state0, spec["horizon"], save_every=spec["save_every"], integrator=integrator(spec),
                  save=default_save)
    k = round(spec["trajectories"]["every"] / spec["save_every"])
    return {"t": sol.ts[::k], **{f: v[::k] for f, v in sol.ys.items()}}


@functools.lru_cache(maxsize=None)
def trajectory_program(spec: SweepSpec, n_agents: int):
    """The jitted one-scenario :func:`trajectory_one` (compiled once per team
    size, on the default device; only for sweeps that ask for trajectories)."""
    del n_agents  # part of the cache key: the shapes differ per team size
    return jax.jit(lambda d: trajectory_one(spec, d))


@dataclasses.dataclass
class Program:
    """The program of one team size, its sharding, and its timings.

    ``batch`` is the scenarios per call (``spec.device_batch`` per device);
    ``compile_seconds`` is the wall time of the per-device lowerings and
    compilations; ``n_compiles`` counts compilation rounds (one per program,
    whatever the device count; each round compiles one executable per local
    device).
    """

    spec: SweepSpec
    n_agents: int
    mesh: Mesh
    batch: int
    fn: object
    compiled: dict | None = None
    compile_seconds: float = 0.0
    n_compiles: int = 0

    @property
    def sharding(self) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec("batch"))

    @property
    def local_devices(self) -> list:
        return [dv for dv in self.mesh.devices.flat if dv.process_index == jax.process_index()]

    def _to_device(self, d: Draw):
        put = lambda a: jax.make_array_from_callback(a.shape, self.sharding, lambda idx, a=a: a[idx])
        return jax.tree.map(put, d)

    def _compile(self, x) -> None:
        t0 = time.perf_counter()
        per = self.spec.device_batch
        shapes = lambda dv: jax.tree.map(
            lambda a: jax.ShapeDtypeStruct((per,) + a.shape[1:], a.dtype, sharding=SingleDeviceSharding(dv)), x)
        devs = self.local_devices
        if not devs:
            raise ValueError(f"none of the sweep's devices belongs to process {jax.process_index()}; "
                             "pass devices that include this process's (jax.local_devices())")
        # Lowering (tracing) here, in the caller's thread and configuration;
        # only the XLA compilations run in threads.
        lowered = [self.fn.lower(shapes(dv)) for dv in devs]
        with concurrent.futures.ThreadPoolExecutor(len(devs)) as pool:
            self.compiled = dict(zip(devs, pool.map(lambda low: low.compile(), lowered)))
        self.compile_seconds = time.perf_counter() - t0
        self.n_compiles += 1

    def __call__(self, d: Draw) -> dict:
        """Summaries of a padded batch of draws (NumPy in, NumPy out)."""
        x = self._to_device(d)  # the NamedSharding places each device's shard
        if self.compiled is None:
            self._compile(x)
        leaves, tree = jax.tree.flatten(x)
        shards = [{s.device: s.data for s in leaf.addressable_shards} for leaf in leaves]
        outs = {dv: fn(jax.tree.unflatten(tree, [s[dv] for s in shards])) for dv, fn in self.compiled.items()}
        glue = lambda *parts: jax.make_array_from_single_device_arrays(
            (self.batch,) + parts[0].shape[1:], self.sharding, list(parts))
        out = jax.tree.map(glue, *outs.values())
        if len({dv.process_index for dv in self.mesh.devices.flat}) > 1:
            from jax.experimental import multihost_utils
            out = multihost_utils.process_allgather(out, tiled=True)
        return jax.tree.map(np.asarray, out)


def program(spec: SweepSpec, n_agents: int, devices: tuple | None = None) -> Program:
    """The (lazily compiled, cached) program for team size ``n_agents`` over
    ``devices`` (default: every device of every process)."""
    return _program(spec, n_agents, tuple(jax.devices()) if devices is None else tuple(devices))


@functools.lru_cache(maxsize=None)
def _program(spec: SweepSpec, n_agents: int, devs: tuple) -> Program:
    mesh = Mesh(np.asarray(devs), ("batch",))
    batch = spec.device_batch * len(devs)
    fn = jax.jit(lambda ds: summarize_batch(spec, ds))
    return Program(spec=spec, n_agents=n_agents, mesh=mesh, batch=batch, fn=fn)
