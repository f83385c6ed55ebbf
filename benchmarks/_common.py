"""Shared pieces of the benchmark scripts: timing, the benchmark workload
(Simulation 2 started after its stiff phase), teams of any size, and the
machine description. Only the public ``mrmjax`` API is used.

Every timing here excludes compilation (compiled with ``jit(...).lower().compile()``
first and timed apart), calls ``block_until_ready`` and reports the median of
repeats with its spread.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import statistics
import time
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax

HERE = pathlib.Path(__file__).resolve().parent


def use_every_core() -> int:
    """Expose one XLA CPU device per core this process may run on (call
    before anything touches a device).

    XLA's CPU backend runs these programs on one thread per device, so a
    batch sharded over ``os.cpu_count()`` devices is what uses the whole CPU;
    an unsharded computation still runs on device 0. Returns the device count.
    """
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    jax.config.update("jax_num_cpu_devices", cores)
    return len(jax.devices())


# -- timing ----------------------------------------------------------------------------
def block(x):
    return jax.tree.map(lambda a: a.block_until_ready() if hasattr(a, "block_until_ready") else a, x)


def stats(samples: list[float]) -> dict:
    s = sorted(samples)
    q = np.percentile(s, [25, 75]) if len(s) > 1 else (s[0], s[0])
    return dict(median=statistics.median(s), min=s[0], max=s[-1], iqr=float(q[1] - q[0]), n=len(s), samples=s)


def time_call(fn: Callable, *args, repeats: int = 5, min_total: float = 0.0, max_repeats: int = 50,
              warmup: bool = True) -> dict:
    """Median wall time of ``fn(*args)`` (already compiled), ``block_until_ready``
    on the result, after one untimed warm-up call (unless ``warmup=False``, for
    long calls whose first run was already made). Keeps repeating until
    ``repeats`` samples and ``min_total`` seconds are both reached."""
    if warmup:
        block(fn(*args))
    out, total = [], 0.0
    while len(out) < repeats or (total < min_total and len(out) < max_repeats):
        t0 = time.perf_counter()
        block(fn(*args))
        dt = time.perf_counter() - t0
        out.append(dt)
        total += dt
    return stats(out)


def compile_fn(fn: Callable, *args, **jit_kw):
    """``(compiled, seconds)``: trace, lower and compile ``jit(fn)`` for ``args``."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn, **jit_kw).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def flops_of(compiled) -> float | None:
    """Floating-point operations of one call, from XLA's cost analysis."""
    try:
        ca = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - not every backend has it
        return None
    if isinstance(ca, (list, tuple)):
        ca = ca[0] if ca else None
    if not ca:
        return None
    return float(ca.get("flops", float("nan")))


def machine() -> dict:
    cpu = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    dev = jax.devices()[0]
    return dict(host=platform.node(), cpu=cpu, cores=os.cpu_count(), platform=platform.platform(),
                python=platform.python_version(), jax=jax.__version__, jaxlib=jax.lib.__version__ if hasattr(jax.lib, "__version__") else None,
                numpy=np.__version__, device_kind=dev.device_kind, backend=jax.default_backend(),
                devices=len(jax.devices()), mrmjax=mrmjax.__version__,
                time_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))


def write_json(path: pathlib.Path, obj: Any) -> None:
    path.write_text(json.dumps(obj, indent=2, default=_jsonable) + "\n")


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


# -- the workload ------------------------------------------------------------------------
def team_scenario(n: int, controller: str = "c29", dtype=jnp.float64) -> mrmjax.Scenario:
    """Simulation 2's gains, arm and leader on a ring of ``n`` agents with leader
    access for every other agent; the Table 1 initial rows repeated (``n = 4``
    with ``c29`` is exactly Simulation 2, ``c43`` exactly Simulation 3)."""
    if n == 4:
        sc = mrmjax.load_scenario("sim2", dtype=dtype, overrides={"controller": controller})
        if controller == "c43":
            sc = mrmjax.load_scenario("sim3", dtype=dtype)
        return sc
    base = mrmjax.read_config("sim2")["initial"]
    rep = lambda rows: [rows[i % len(rows)] for i in range(n)]
    edges = [[i + 1, (i + 1) % n + 1] for i in range(n)]
    over = {"controller": controller,
            "graph": {"n_agents": n, "edges": edges, "leader_access": list(range(1, n + 1, 2))},
            "initial": {"q": rep(base["q"]), "qd": rep(base["qd"]), "vhat": rep(base["vhat"])}}
    if controller == "c43":
        over["gains"] = {"k5": 10.0, "k6": 10.0, "gamma3": 1.0, "gamma4": 1.0}
    return mrmjax.load_scenario("sim2", dtype=dtype, overrides=over)


def error_save(params, state, t):
    """What a throughput rollout records: each agent's tracking error norm."""
    x, _ = mrmjax.measure(params, state)
    x0 = params.leader.derivatives(t, 0)[0]
    return jnp.linalg.norm(x - x0, axis=-1)


def tracking_cost(horizon: float, integrator):
    """``cost(gains, params, states)``: the mean squared tracking error of a
    batch rollout over ``horizon`` (samples every 50 ms), what the gradient
    benchmarks differentiate."""
    def cost(gains, params, states):
        sol = mrmjax.rollout_batch(params.replace(gains=gains), states, horizon, save_every=0.05,
                                   integrator=integrator, save=error_save)
        return jnp.mean(jnp.square(sol.ys))
    return cost


def x_save(params, state, t):
    """Task-space positions (for accuracy checks)."""
    return mrmjax.measure(params, state)[0]


_WARM_CACHE: dict = {}
#: (warm-up end, RK4 schedule through the stiff phase, fixed step after it), spec section 7.
WARM = {"c29": (1.0, ((1.0, 2.5e-5),), 1e-3), "c43": (2.0, ((1.0, 6.25e-6), (2.0, 5e-5)), 5e-4)}


def warm_state(n: int = 4, controller: str = "c29", dtype=jnp.float64):
    """``(params, state)`` of an ``n``-agent team after the stiff phase.

    Simulation 2 (``c29``) or 3 (``c43``) is integrated through its stiff start
    in float64 with the step schedule of spec section 7 (to 1 s, resp. 2 s);
    the leader is phase-shifted by that time, so a rollout from ``t = 0``
    continues the paper's trajectory exactly for ``n = 4``. For other ``n`` the
    four agents' states are repeated around a ring of ``n`` (all of them are
    near the leader by then, so the team starts close to consensus).
    """
    if controller not in _WARM_CACHE:
        t_end, sched, _ = WARM[controller]
        sc = team_scenario(4, controller, jnp.float64)
        integ = mrmjax.RK4(dt=sched[-1][1], schedule=sched)
        sol = mrmjax.simulate(sc.params, sc.state0, t_end, save_every=t_end / 4, integrator=integ, save=error_save)
        if bool(sol.health.nonfinite):
            raise RuntimeError(f"warm-up of {controller} went non-finite")
        _WARM_CACHE[controller] = jax.device_get(sol.final)
    s4 = _WARM_CACHE[controller]
    params = shift_leader(team_scenario(n, controller, jnp.float64).params, WARM[controller][0])
    state = jax.tree.map(lambda a: np.asarray(a)[np.arange(n) % 4], s4)
    cast = lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a
    return jax.tree.map(cast, params), jax.tree.map(cast, state)


def shift_leader(params, t0: float):
    """The same leader, started ``t0`` seconds later (a phase shift of the circle)."""
    lead = params.leader
    return params.replace(leader=dataclasses.replace(lead, phase=lead.phase + lead.omega * t0))


def perturbed(state, batch: int, scale: float = 0.01, seed: int = 0):
    """``batch`` copies of ``state`` (new leading axis), joints, joint rates and
    observer perturbed by ``scale`` (member 0 unperturbed)."""
    rng = np.random.default_rng(seed)

    def rep(a, pert):
        a = np.asarray(a)
        out = np.broadcast_to(a, (batch,) + a.shape).copy()
        if pert:
            out[1:] += scale * rng.standard_normal(out[1:].shape)
        return jnp.asarray(out, a.dtype)

    return state.replace(**{k: rep(v, k in ("q", "qd", "vhat")) for k, v in state.fields.items()})


def library_step(params, states, h, t=0.3):
    """``(fn, args)``: one RK4 step of a batch as ``mrmjax.rollout_batch`` takes
    it: for controller (29) on planar arms the closed-form hot path on
    ``(N, B)`` columns with its fusion barriers; otherwise ``vmap`` of
    ``mrmjax.rk4_step`` on the generic pipeline."""
    dtype = states.q.dtype
    t, h = jnp.asarray(t, dtype), jnp.asarray(h, dtype)
    if mrmjax.implementation(params) is not None:  # the registered closed form's batch-minor columns
        field = mrmjax.system_for(params).batched(False)
        rates = lambda y, tt: field.rates(y, tt)
        return (lambda y, tt: mrmjax.rk4_step(rates, y, tt, h, mrmjax.fusion_barrier)[0]), (field.to_y(states), t)
    f = lambda y, tt: mrmjax.evaluate(params, y, tt)
    return jax.vmap(lambda y, tt: mrmjax.rk4_step(f, y, tt, h, mrmjax.fusion_barrier)[0], in_axes=(0, None)), (states, t)


def shard_batch(params, states, devices: int):
    """``(params, states)`` placed for ``devices`` devices: the batch (leading
    axis of ``states``) split over a one-axis ``Mesh``, ``params`` replicated."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    batch = jax.tree.leaves(states)[0].shape[0]
    if len(jax.devices()) < devices or batch % devices:
        raise ValueError(f"{devices} devices: have {len(jax.devices())}, and the batch {batch} must divide evenly")
    mesh = Mesh(np.array(jax.devices()[:devices]), ("batch",))
    return (jax.device_put(params, NamedSharding(mesh, PartitionSpec())),
            jax.device_put(states, NamedSharding(mesh, PartitionSpec("batch"))))


def per_device(fn: Callable, params, states, devices: int):
    """``(call, compile_s)``: ``fn(params, states_shard)`` compiled once per
    device for its equal shard of the batch (the leading axis of ``states``),
    as ``mrmjax sweep`` runs; ``call()`` dispatches every shard to its own
    device asynchronously and blocks until all are done. Unlike one GSPMD
    program over a mesh, no collective can enter the step loop (a batch-wide
    ``lax.cond`` predicate would otherwise be an all-reduce every step)."""
    batch = jax.tree.leaves(states)[0].shape[0]
    if len(jax.devices()) < devices or batch % devices:
        raise ValueError(f"{devices} devices: have {len(jax.devices())}, and the batch {batch} must divide evenly")
    per = batch // devices
    devs = jax.devices()[:devices]
    args = [(jax.device_put(params, dv), jax.device_put(jax.tree.map(lambda a: a[i * per:(i + 1) * per], states), dv))
            for i, dv in enumerate(devs)]
    t0 = time.perf_counter()
    compiled = [jax.jit(fn).lower(*a).compile() for a in args]
    compile_s = time.perf_counter() - t0

    def call():
        return block([c(*a) for c, a in zip(compiled, args)])

    return call, compile_s


def devices_for(batch: int) -> int:
    """The most devices (at most ``len(jax.devices())``) that divide ``batch``."""
    return max(d for d in range(1, len(jax.devices()) + 1) if batch % d == 0)


def batched_rollout(horizon: float, dt: float, save_every: float, save=error_save, locate_switches: bool = False):
    """``f(params, states) -> Solution``: the fixed-step RK4 rollout of every
    member of the leading axis of ``states`` (parameters shared), by
    :func:`mrmjax.rollout_batch` (the hot path with the batch minor)."""
    integ = mrmjax.RK4(dt=dt, locate_switches=locate_switches)
    return lambda params, states: mrmjax.rollout_batch(params, states, horizon, save_every=save_every,
                                                       integrator=integ, save=save)
