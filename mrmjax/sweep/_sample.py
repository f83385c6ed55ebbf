"""Scenario distributions: one team's graph, bodies, initial state and gains
drawn from an explicit ``jax.random`` key.

Scenario ``i`` of a sweep uses ``fold_in(key(seed), i)`` and nothing else, and
is drawn by one compiled one-scenario program, so the same seed gives
bit-identical scenarios whatever the chunking or device count. Rejection
sampling (a connected Erdős–Rényi or random geometric graph, a non-empty
leader set, an initial posture within reach and away from the singularity)
runs on ``max_tries`` candidates at once and keeps the first that passes; a
scenario none passes is flagged and :func:`draw_scenarios` raises eagerly,
naming the entry to change.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax import complete, path, ring, star
from mrmjax.sweep._config import SweepError, SweepSpec
from mrmjax.sweep._implementation import _Uniforms


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Draw:
    """One scenario's own parameters (a batch of them under ``vmap``).

    ``adjacency`` (N, N) and ``leader_access`` (N,) the graph; ``family`` the
    index into ``graph.families``; ``body`` the true bodies (the planar arm:
    ``l1, l2, m1, m2``, each (N,); a serial arm: ``mass_scale`` (N, links), the
    factor on each link's inertial parameters), ``a_k`` (N, n_k), ``a_d``
    (N, n_d) their parameters; ``q, qd`` (N, n_q), ``vhat`` (N, n_x) the
    initial state; ``ahat_k, ahat_d`` the initial estimates; ``gains`` a dict
    of scalars; ``ok_graph, ok_leader, ok_q`` whether rejection sampling found
    an acceptable candidate; ``implementation`` the drawn ``[implementation]``
    values, ``{impl_<key>: scalar}`` (:func:`mrmjax.sweep._implementation.draw`;
    empty for the continuous model); ``sequence`` with ``graph.sequence``,
    the graphs after the first, ``{"adjacency": (K−1, N, N), "leader_access":
    (K−1, N), "family": (K−1,), "switch_times": (K−1,)}`` (graph ``k`` in
    force from ``switch_times[k−1]``), else empty.
    """

    adjacency: jax.Array
    leader_access: jax.Array
    family: jax.Array
    body: dict
    a_k: jax.Array
    a_d: jax.Array
    q: jax.Array
    qd: jax.Array
    vhat: jax.Array
    ahat_k: jax.Array
    ahat_d: jax.Array
    gains: dict
    ok_graph: jax.Array
    ok_leader: jax.Array
    ok_q: jax.Array
    implementation: dict = dataclasses.field(default_factory=dict)
    sequence: dict = dataclasses.field(default_factory=dict)

    def __getattr__(self, name):  # the planar arm's d.l1, d.m2, ...
        body = self.__dict__.get("body", {})
        if name in body:
            return body[name]
        raise AttributeError(name)


def _connected(a: jax.Array) -> jax.Array:
    """Whether the undirected graph ``a`` is connected (reachability by squaring)."""
    n = a.shape[-1]
    reach = ((a + jnp.eye(n, dtype=a.dtype)) > 0).astype(a.dtype)
    for _ in range(max(1, math.ceil(math.log2(n)))):
        reach = (reach @ reach > 0).astype(a.dtype)
    return jnp.all(reach[0] > 0)


def _first(ok: jax.Array, values: jax.Array):
    """The first candidate whose ``ok`` holds, and whether there was one."""
    i = jnp.argmax(ok)
    return values[i], ok[i]


def _graph(spec: SweepSpec, n: int, rand: _Uniforms):
    g = spec["graph"]
    tries, families = g["max_tries"], g["families"]
    # Erdős–Rényi G(n, p) conditioned on connectivity.
    upper = jnp.triu(rand.take((tries, n, n)) < g["edge_probability"], 1)
    cands = (upper | jnp.swapaxes(upper, -1, -2)).astype(jnp.float64)
    er, ok_er = _first(jax.vmap(_connected)(cands), cands)
    geo, ok_geo = er, ok_er
    if "geometric" in families:
        # Random geometric graph: points uniform in the unit square, an edge
        # between any two closer than geometric_radius; conditioned on connectivity.
        pts = rand.take((tries, n, 2))
        dist = jnp.linalg.norm(pts[:, :, None] - pts[:, None, :], axis=-1)
        cands = ((dist < g["geometric_radius"]) & ~jnp.eye(n, dtype=bool)).astype(jnp.float64)
        geo, ok_geo = _first(jax.vmap(_connected)(cands), cands)
    # Fixed families under a random relabelling of the agents.
    fixed = {"ring": ring, "path": path, "star": star, "complete": complete}
    perm = rand.permutation(n)
    drawn = {"random": er, "geometric": geo}
    stack = jnp.stack([drawn[fam] if fam in drawn else jnp.asarray(fixed[fam](n))[perm][:, perm] for fam in families])
    family = rand.integer(0, len(families) - 1)
    oks = jnp.stack([{"random": ok_er, "geometric": ok_geo}.get(fam, jnp.asarray(True)) for fam in families])
    ok_graph = oks[family]
    # Leader access: a set of a drawn size, or each agent with a probability, never empty.
    if "leader_probability" in g:
        masks = rand.take((tries, n)) < g["leader_probability"]
        mask, ok_leader = _first(jnp.any(masks, -1), masks)
    else:
        lo, hi = g["leader_count"]
        count = rand.integer(lo, hi)
        mask, ok_leader = jnp.argsort(rand.permutation(n)) < count, jnp.asarray(True)
    return stack[family], jnp.where(mask, g["leader_weight"], 0.0), family, ok_graph, ok_leader


def _posture(spec: SweepSpec, l1, l2, rand: _Uniforms):
    """The team's initial joints: each end effector uniform in the disc of
    ``task_radius`` around the leader's start, elbow up or down at random,
    ``|sin q2| ≥ min_abs_sin_q2`` (inverse kinematics with the TRUE lengths)."""
    ini, lead = spec["initial"], spec["leader"]
    n, tries = l1.shape[0], ini["max_tries"]
    x0 = jnp.asarray(lead["center"]) + lead["radius"] * jnp.array([jnp.cos(lead["phase"]), jnp.sin(lead["phase"])])
    rad = ini["task_radius"] * jnp.sqrt(rand.take((n, tries)))
    th = rand.uniform(0.0, 2 * jnp.pi, (n, tries))
    sign = jnp.where(rand.take((n, tries)) < 0.5, 1.0, -1.0)
    x = x0 + rad[..., None] * jnp.stack([jnp.cos(th), jnp.sin(th)], -1)
    l1, l2 = l1[:, None], l2[:, None]
    c2 = (jnp.sum(x**2, -1) - l1**2 - l2**2) / (2 * l1 * l2)
    s2 = sign * jnp.sqrt(jnp.clip(1 - c2**2, 0.0, 1.0))
    q2 = jnp.arctan2(s2, jnp.clip(c2, -1.0, 1.0))
    q1 = jnp.arctan2(x[..., 1], x[..., 0]) - jnp.arctan2(l2 * s2, l1 + l2 * c2)
    ok = (jnp.abs(c2) <= 1) & (jnp.abs(s2) >= ini["min_abs_sin_q2"])
    return jax.vmap(_first)(ok, jnp.stack([q1, q2], -1))


def _draw(spec: SweepSpec, n: int, rand: _Uniforms) -> Draw:
    r, ini, lead = spec["robot"], spec["initial"], spec["leader"]
    adjacency, access, family, ok_graph, ok_leader = _graph(spec, n, rand)

    ls, ms = r["length_spread"], r["mass_spread"]
    l1 = r["l1"] * (1 + rand.uniform(-ls, ls, (n,)))
    l2 = r["l2"] * (1 + rand.uniform(-ls, ls, (n,)))
    m1 = r["m1"] * (1 + rand.uniform(-ms, ms, (n,)))
    m2 = r["m2"] * (1 + rand.uniform(-ms, ms, (n,)))
    lg1, lg2 = l1 * (r["lg1"] / r["l1"]), l2 * (r["lg2"] / r["l2"])  # centres of mass scale with the links
    body = {"l1": l1, "l2": l2, "m1": m1, "m2": m2, "lg1": lg1, "lg2": lg2}
    a_k, a_d = spec.robot.kinematic_params(body), spec.robot.dynamic_params(body)  # the arm's maps, not a copy

    q, ok_q = _posture(spec, l1, l2, rand)
    qd = rand.uniform(-ini["qd_max"], ini["qd_max"], (n, 2))
    th0 = lead["phase"]
    xd0 = lead["radius"] * lead["omega"] * jnp.array([-jnp.sin(th0), jnp.cos(th0)])
    return _rest(spec, n, rand, adjacency, access, family, {k: body[k] for k in ("l1", "l2", "m1", "m2")}, a_k, a_d,
                 q, ok_q, qd, xd0, ok_graph, ok_leader)


def _draw_serial(spec: SweepSpec, n: int, rand: _Uniforms) -> Draw:
    """A serial arm's team: each link's inertial parameters ``π_b`` scaled by
    ``1 + U(−s, s)`` (``s = robot.mass_spread``; a uniform change of density,
    so every link stays physical), ``a_d = K π``; the description's ``a_k``;
    joints ``initial.q + U(−q_spread, q_spread)``, ``|det J| ≥ min_abs_det_j``
    (the TRUE Jacobian)."""
    robot, ini = spec.robot, spec["initial"]
    adjacency, access, family, ok_graph, ok_leader = _graph(spec, n, rand)
    extra = (robot.armature + robot.friction) * robot.n_q  # rotor inertias and frictions: not scaled
    ms, links = spec["robot"]["mass_spread"], (robot.n_pi - extra) // 10
    scale = 1 + rand.uniform(-ms, ms, (n, links))
    pi = jnp.asarray(robot.pi_nominal) * jnp.concatenate([jnp.repeat(scale, 10, -1), jnp.ones((n, extra))], -1)
    a_d = pi @ jnp.asarray(robot.base_map).T
    a_k = jnp.broadcast_to(jnp.asarray(robot.k_nominal), (n, robot.n_k))
    tries, sq = ini["max_tries"], ini["q_spread"]
    cand = jnp.asarray(ini["q"]) + rand.uniform(-sq, sq, (n, tries, robot.n_q))
    det = jax.vmap(jax.vmap(lambda q_, ak: jnp.linalg.det(robot.jacobian(q_, ak)), in_axes=(0, None)))(cand, a_k)
    q, ok_q = jax.vmap(_first)(jnp.abs(det) >= ini["min_abs_det_j"], cand)
    qd = rand.uniform(-ini["qd_max"], ini["qd_max"], (n, robot.n_q))
    xd0 = spec.leader.derivatives(jnp.asarray(0.0), 1)[1]
    return _rest(spec, n, rand, adjacency, access, family, {"mass_scale": scale}, a_k, a_d, q, ok_q, qd, xd0,
                 ok_graph, ok_leader)


def _rest(spec, n, rand, adjacency, access, family, body, a_k, a_d, q, ok_q, qd, xd0, ok_graph, ok_leader) -> Draw:
    """The draws every arm shares, in a fixed order: ``v̂(0)`` around ``Ẋ0(0)``,
    the estimates' relative errors, the gains."""
    ini = spec["initial"]
    vhat = xd0 + rand.uniform(-ini["vhat_spread"], ini["vhat_spread"], (n, xd0.shape[-1]))
    ek, ed = ini["ahat_k_error"], ini["ahat_d_error"]
    ahat_k = a_k * (1 + rand.uniform(-ek, ek, a_k.shape))
    ahat_d = a_d * (1 + rand.uniform(-ed, ed, a_d.shape))
    gains = {name: jnp.asarray(lo, jnp.float64) if lo == hi else rand.uniform(lo, hi)
             for name, (lo, hi) in sorted(spec.gains.items())}
    return Draw(adjacency=adjacency, leader_access=access, family=family, body=body, a_k=a_k, a_d=a_d, q=q, qd=qd,
                vhat=vhat, ahat_k=ahat_k, ahat_d=ahat_d, gains=gains, ok_graph=ok_graph, ok_leader=ok_leader, ok_q=jnp.all(ok_q))


def n_uniforms(spec: SweepSpec, n: int) -> int:
    """How many uniforms one scenario of ``n`` agents consumes."""
    count = _Uniforms(None)
    jax.eval_shape(lambda: (_draw_serial if spec.serial else _draw)(spec, n, count))
    return count.used


def draw_one(spec: SweepSpec, n: int, key) -> Draw:
    """One scenario of ``n`` agents from ``key`` (pure; vmap it over keys);
    its ``[implementation]`` values from their own stream of ``key``, so the
    team is the one the same file without that table draws."""
    d = (_draw_serial if spec.serial else _draw)(spec, n, _Uniforms(
        jax.random.uniform(key, (n_uniforms(spec, n),), jnp.float64)))
    if spec.sampled:
        from mrmjax.sweep._implementation import draw
        d = dataclasses.replace(d, implementation=draw(spec.implementation, key))
    if "sequence" in spec["graph"]:
        d = _sequence(spec, n, key, d)
    return d


def _sequence(spec: SweepSpec, n: int, key, d: Draw) -> Draw:
    """``graph.sequence``: the graphs after the first, each drawn as the first
    (families, rejection sampling, its own leader set), from their own stream
    of the scenario's key (``fold_in(key, 3)``: the first graph and the rest of
    the team are those of the file without it); each graph's dwell uniform on
    ``dwell``, rounded up to a whole number (≥ 1) of save intervals, the
    switch times their running sums (those past the horizon never act)."""
    k = spec["graph"]["sequence"]["graphs"]
    lo, hi = spec["graph"]["sequence"]["dwell"]
    every = spec["save_every"]

    def draws(rand):
        graphs = [_graph(spec, n, rand) for _ in range(k - 1)]
        dwell = rand.uniform(lo, hi, (k - 1,))
        return graphs, dwell

    count = _Uniforms(None)
    jax.eval_shape(lambda: draws(count))
    graphs, dwell = draws(_Uniforms(jax.random.uniform(jax.random.fold_in(key, 3), (count.used,), jnp.float64)))
    steps = jnp.maximum(jnp.ceil(dwell / every - 1e-9), 1.0)  # whole save intervals
    times = jnp.cumsum(steps) * every
    adj, access, family, ok_graph, ok_leader = (jnp.stack(x) for x in zip(*graphs))
    return dataclasses.replace(d, sequence={"adjacency": adj, "leader_access": access, "family": family,
                                            "switch_times": times},
                               ok_graph=d.ok_graph & jnp.all(ok_graph), ok_leader=d.ok_leader & jnp.all(ok_leader))


@functools.lru_cache(maxsize=None)
def _sampler(spec: SweepSpec, n: int):
    root = jax.random.key(spec["seed"])
    return jax.jit(lambda i: draw_one(spec, n, jax.random.fold_in(root, i)))


def draw_scenarios(spec: SweepSpec, n: int, indices) -> Draw:
    """The scenarios ``indices`` (global, 0-based) of team size ``n``, as a
    batched :class:`Draw` of NumPy arrays. Raises :class:`SweepError` when
    rejection sampling found nothing for some scenario, naming the entry to change."""
    idx = np.asarray(indices, dtype=np.uint32)
    # One scenario per call of one compiled program: XLA's vectorised
    # transcendentals round differently at different batch widths, and a draw
    # must not depend on which scenarios share its chunk.
    one = _sampler(spec, n)
    d = jax.tree.map(lambda *a: np.stack(a), *[jax.tree.map(np.asarray, one(jnp.uint32(i))) for i in idx])
    checks = (("ok_graph", "graph.edge_probability or graph.geometric_radius (raise it) or graph.max_tries",
               "no connected random graph"),
              ("ok_leader", "graph.leader_probability (raise it) or graph.max_tries", "no non-empty leader set"),
              ("ok_q", "initial.q_spread, initial.min_abs_det_j or initial.max_tries" if spec.serial else
               "initial.task_radius, initial.min_abs_sin_q2 or initial.max_tries",
               "no initial posture within reach and away from the singularity"))
    for field, fix, what in checks:
        bad = ~getattr(d, field)
        if np.any(bad):
            raise SweepError(f"scenario {int(idx[np.argmax(bad)])} (N = {n}): {what} in the tries allowed; change {fix}")
    return d
