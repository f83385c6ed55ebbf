"""Communication graphs (spec section 1): adjacency, leader access, L and H.

Validation runs eagerly on NumPy arrays, before anything is traced; inside a
rollout the graph is two array leaves (``adjacency``, ``leader_access``), so one
compiled program serves every graph of the same size.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np


class GraphError(ValueError):
    """An adjacency / leader-access pair the theory does not cover."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Graph:
    """Follower graph plus the virtual leader's edges.

    Attributes:
      adjacency: ``A`` (N, N), zero diagonal, entries ≥ 0; ``A_ij > 0`` means
        agent ``i`` receives from agent ``j`` (row ``i`` is what ``i`` hears).
        Symmetric for the paper's undirected graphs (spec sections 1 and 10).
      leader_access: ``b`` (N,), ``b_i = a_i0 ≥ 0``.
    """

    adjacency: jax.Array
    leader_access: jax.Array

    @property
    def n_agents(self) -> int:
        return self.adjacency.shape[-1]

    def active(self, t) -> "Graph":
        """The graph in force at ``t``: this one (see :class:`SwitchingGraph`)."""
        return self


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SwitchingGraph:
    """A piecewise-constant sequence of graphs (spec section 10): graph ``k``
    is in force on ``[times[k-1], times[k])`` (graph 0 from the start).

    A rollout takes the graph of each save interval at the interval's middle
    (:meth:`active`), so a switch time acts at the nearest save time: the
    scenario parser requires them on the save grid, where both integrators
    end a step; no step then straddles a switch. A sample saved at a switch
    time reports the graph of the interval it ends.

    Attributes:
      adjacency: (K, N, N), each as :attr:`Graph.adjacency`.
      leader_access: (K, N).
      times: (K − 1,) switch times in seconds, increasing.
    """

    adjacency: jax.Array
    leader_access: jax.Array
    times: jax.Array

    @property
    def n_agents(self) -> int:
        return self.adjacency.shape[-1]

    def active(self, t) -> Graph:
        """The :class:`Graph` in force at ``t`` (right-continuous); leading
        batch axes of the leaves are kept."""
        k = jnp.sum(self.times <= t, axis=-1)
        pick = lambda a, extra: jnp.take_along_axis(a, k.reshape(k.shape + (1,) * (extra + 1)), axis=k.ndim)[
            (slice(None),) * k.ndim + (0,)]
        return Graph(pick(self.adjacency, 2), pick(self.leader_access, 1))


def laplacian(adjacency: jax.Array) -> jax.Array:
    """``L = diag(A 1) − A`` (in-degrees on the diagonal for a directed graph);
    leading batch axes (a stack of graphs) are kept."""
    return jnp.sum(adjacency, -1)[..., None] * jnp.eye(adjacency.shape[-1], dtype=adjacency.dtype) - adjacency


def h_matrix(graph: Graph) -> jax.Array:
    """``H = L + diag(b)`` (Lemma 2); of every graph of a :class:`SwitchingGraph`, (K, N, N)."""
    b = graph.leader_access
    return laplacian(graph.adjacency) + b[..., None] * jnp.eye(b.shape[-1], dtype=b.dtype)


def lambda_min_h(graph: Graph) -> jax.Array:
    """Smallest eigenvalue of a symmetric ``H`` (Lemma 3's ``λmin(H)``); for a
    directed graph use :func:`min_real_eig_h`."""
    return jnp.linalg.eigvalsh(h_matrix(graph))[..., 0]


def min_real_eig_h(adjacency, leader_access) -> float:
    """``min Re λ(H)`` of any graph, directed or not (NumPy, eager): positive
    iff every agent is reached from the leader by a directed path (spec
    section 10)."""
    a = np.asarray(adjacency, np.float64)
    h = np.diag(a.sum(-1)) - a + np.diag(np.asarray(leader_access, np.float64))
    return float(np.linalg.eigvals(h).real.min())


def is_symmetric(adjacency) -> bool:
    """Whether ``A`` is symmetric (an undirected graph) to 1e-12."""
    a = np.asarray(adjacency, np.float64)
    return bool(np.allclose(a, a.T, rtol=0, atol=1e-12))


def unreached(adjacency, leader_access) -> list[int]:
    """The agents (0-based) that no directed path from the leader reaches:
    information flows from ``j`` to ``i`` where ``A_ij > 0``, and from the
    leader to ``i`` where ``b_i > 0``."""
    a, b = np.asarray(adjacency), np.asarray(leader_access)
    seen, stack = set(np.nonzero(b > 0)[0].tolist()), list(np.nonzero(b > 0)[0].tolist())
    while stack:
        j = stack.pop()
        for i in np.nonzero(a[:, j] > 0)[0].tolist():
            if i not in seen:
                seen.add(i)
                stack.append(i)
    return [i for i in range(a.shape[0]) if i not in seen]


def _components(a: np.ndarray) -> list[list[int]]:
    n, seen, comps = a.shape[0], set(), []
    for s in range(n):
        if s in seen:
            continue
        stack, comp = [s], []
        seen.add(s)
        while stack:
            i = stack.pop()
            comp.append(i)
            for j in np.nonzero(a[i] > 0)[0]:
                if int(j) not in seen:
                    seen.add(int(j))
                    stack.append(int(j))
        comps.append(sorted(comp))
    return comps


def validate(adjacency, leader_access, *, allow_indefinite: bool = False, directed: bool = False,
             where: str = "graph") -> tuple[np.ndarray, np.ndarray]:
    """Check a graph eagerly and return it as float64 NumPy arrays.

    Raises :class:`GraphError` naming what is wrong and how to mend it: shapes,
    non-finite or negative weights (all named), self-loops, asymmetry (unless
    ``directed``), a disconnected graph or no agent with leader access
    (undirected: ``H`` singular, Lemma 2), agents no directed path from the
    leader reaches (directed: ``H`` has an eigenvalue with real part ≤ 0);
    the last three unless ``allow_indefinite``.
    """
    a = np.asarray(adjacency, dtype=np.float64)
    b = np.asarray(leader_access, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise GraphError(f"{where}.adjacency must be a square N×N matrix, got shape {a.shape}")
    n = a.shape[0]
    if n < 2:
        raise GraphError(f"{where}: a team needs at least 2 agents, got N = {n}")
    if b.shape != (n,):
        raise GraphError(f"{where}.leader_access must have one entry per agent, shape ({n},), got {b.shape}: "
                         "give one weight b_i ≥ 0 per agent")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise GraphError(f"{where}: adjacency and leader_access must be finite (found NaN or inf)")
    if np.any(a < 0):
        shown = ", ".join(f"A[{i + 1},{j + 1}] = {a[i, j]:g}" for i, j in np.argwhere(a < 0))
        raise GraphError(f"{where}.adjacency has negative weights ({shown}, 1-based); weights must be ≥ 0")
    if np.any(b < 0):
        shown = ", ".join(f"b[{i + 1}] = {b[i]:g}" for i in np.nonzero(b < 0)[0])
        raise GraphError(f"{where}.leader_access has negative weights ({shown}, 1-based); weights must be ≥ 0")
    if np.any(np.diag(a) != 0):
        i = int(np.nonzero(np.diag(a))[0][0])
        raise GraphError(f"{where}.adjacency has a self-loop at agent {i + 1}; set the diagonal to 0")
    if not directed and not is_symmetric(a):
        i, j = np.argwhere(~np.isclose(a, a.T, rtol=0, atol=1e-12))[0]
        raise GraphError(f"{where}.adjacency is not symmetric: A[{i + 1},{j + 1}] = {a[i, j]} but "
                         f"A[{j + 1},{i + 1}] = {a[j, i]}; the paper's graphs are undirected, so give each edge both "
                         "ways, or set directed = true (A[i,j] > 0: agent i receives from agent j)")
    if directed and not allow_indefinite:
        missing = unreached(a, b)
        if missing:
            raise GraphError(f"{where}: agents {', '.join(str(i + 1) for i in missing)} are reached by no directed path "
                             "from the leader (A[i,j] > 0 carries j → i, leader_access carries the leader → i), so "
                             "H has an eigenvalue with real part ≤ 0: add an edge into them from a reached agent or "
                             "the leader (or set allow_indefinite_h = true to simulate anyway)")
    elif not allow_indefinite:
        comps = _components(a)
        if len(comps) > 1:
            shown = "; ".join("{" + ", ".join(str(i + 1) for i in c) + "}" for c in comps)
            raise GraphError(f"{where} is disconnected: components {shown}. Lemma 2 needs a connected graph: "
                             "add an edge between the components (or set allow_indefinite_h = true to simulate anyway)")
        if not np.any(b > 0):
            raise GraphError(f"{where}: no agent has leader access, so H = L is singular (Lemma 2). "
                             "Give at least one agent leader access (or set allow_indefinite_h = true to simulate anyway)")
    return a, b


def make_graph(adjacency, leader_access, *, allow_indefinite: bool = False, directed: bool = False) -> Graph:
    """A validated :class:`Graph` (see :func:`validate`)."""
    a, b = validate(adjacency, leader_access, allow_indefinite=allow_indefinite, directed=directed)
    return Graph(jnp.asarray(a), jnp.asarray(b))


# -- generators -----------------------------------------------------------------
def from_edges(n: int, edges, *, one_based: bool = True, directed: bool = False) -> np.ndarray:
    """Adjacency from an edge list ``[i, j]`` or ``[i, j, weight]`` (weight 1
    by default): both ``A_ij`` and ``A_ji``, or with ``directed`` only
    ``A_ij`` (``i ← j``: agent ``i`` receives from agent ``j``)."""
    a = np.zeros((n, n))
    off = 1 if one_based else 0
    for e in edges:
        if len(e) not in (2, 3):
            raise GraphError(f"edge {list(e)} must be [i, j] or [i, j, weight]")
        i, j = int(e[0]) - off, int(e[1]) - off
        if not (0 <= i < n and 0 <= j < n):
            raise GraphError(f"edge {list(e)} names an agent outside 1..{n}" if one_based else
                             f"edge {list(e)} names an agent outside 0..{n - 1}")
        w = float(e[2]) if len(e) == 3 else 1.0
        a[i, j] = w
        if not directed:
            a[j, i] = w
    return a


def ring(n: int) -> np.ndarray:
    return from_edges(n, [(i, (i + 1) % n) for i in range(n)], one_based=False)


def path(n: int) -> np.ndarray:
    return from_edges(n, [(i, i + 1) for i in range(n - 1)], one_based=False)


def star(n: int) -> np.ndarray:
    return from_edges(n, [(0, i) for i in range(1, n)], one_based=False)


def complete(n: int) -> np.ndarray:
    return np.ones((n, n)) - np.eye(n)


def random_connected(n: int, p: float, seed: int, *, max_tries: int = 10_000) -> np.ndarray:
    """Erdős–Rényi G(n, p) conditioned on connectivity (rejection sampling)."""
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        upper = np.triu(rng.random((n, n)) < p, 1)
        a = (upper | upper.T).astype(np.float64)
        if len(_components(a)) == 1:
            return a
    raise GraphError(f"no connected G({n}, {p}) drawn in {max_tries} tries; raise p")


def paper_graph(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The paper's graphs (spec section 8; the edge sets are an assumption, the
    figures being missing): (a) ring 1–2–3–4–1 with the leader → 3, 4;
    (b) path 1–2–3–4–5 with the leader → 5."""
    if name == "a":
        return ring(4), np.array([0.0, 0.0, 1.0, 1.0])
    if name == "b":
        return path(5), np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    raise GraphError(f"paper graph {name!r} is unknown; use 'a' or 'b'")
