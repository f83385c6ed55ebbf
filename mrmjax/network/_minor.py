"""The component-major layout of the generic pipeline (:func:`mrmjax.network._system.evaluate_generic`).

Every array of the network's state has its COMPONENTS first and the agent
(then the batch, if any) LAST: ``q`` is ``(n_q, N)`` for one team and
``(n_q, N, B)`` for a batch of ``B`` teams, ``W`` ``(n_x, n_k, N, B)``. The
robot models and the laws index components (``q[0]`` is one contiguous
``(N, B)`` array) and combine them element-wise, so XLA's loops run over
the agents and the batch together, never over a minor dimension of 2 or
3, and no ``vmap`` is needed: a model's methods and the laws of
:mod:`mrmjax._controller` take one agent's arrays or any number of
trailing axes alike. (A batch under ``vmap`` would put the batch FIRST at
every stack and every small ``dot_general``: docs/performance.md.)

A :class:`Layout` knows where the batch is and lays the parameters out to
match: per-agent leaves (``a_k``, ``a_d``, base offsets, torque limits) as
``(k, N)`` (``(k, N, 1)`` shared by a batch, ``(k, N, B)`` with one set per
member), per-team scalars (gains, ``w0``) broadcast as they are (``()`` or
``(B,)``), the leader's derivatives and the graph's consensus sums.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mrmjax.robots.team import MixedTeam, by_group


def to_minor(tree, batch: bool):
    """Agent-first leaves (``(N, *c)``, or ``(B, N, *c)`` with ``batch``) as
    component-major ones (``(*c, N)``, ``(*c, N, B)``)."""
    def move(a):
        lead = 2 if batch else 1
        return jnp.transpose(a, tuple(range(lead, a.ndim)) + tuple(reversed(range(lead))))
    return jax.tree.map(move, tree)


def from_minor(tree, batch: bool):
    """The inverse of :func:`to_minor`."""
    def move(a):
        lead = 2 if batch else 1
        n_c = a.ndim - lead
        return jnp.transpose(a, tuple(reversed(range(n_c, a.ndim))) + tuple(range(n_c)))
    return jax.tree.map(move, tree)


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where the batch is: ``batch`` (a trailing batch axis ``B``) and
    ``batch_params`` (every ``params`` leaf has a leading batch axis: one
    network per member)."""

    batch: bool = False
    batch_params: bool = False

    @property
    def agent_axis(self) -> int:
        """The agent axis of a component-major array, from the end."""
        return -2 if self.batch else -1

    def agent(self, v):
        """A per-agent parameter leaf ``(N, *c)`` (``(B, N, *c)`` batched) laid
        out against the state: ``(*c, N)``, ``(*c, N, 1)`` or ``(*c, N, B)``;
        None stays None, and a scalar (one limit for every joint) is itself."""
        if v is None or jnp.ndim(v) == 0:
            return v
        if self.batch_params:
            return to_minor(v, True)
        v = to_minor(v, False)
        return v[..., None] if self.batch else v

    def leader(self, leader, t, order: int) -> jax.Array:
        """The leader's derivatives to ``order``: ``(order + 1, n_x)``, or
        ``(order + 1, n_x, B)`` where the leader (``batch_params``) or ``t``
        (``(B,)``: one time per member) is batched."""
        derivs = lambda ld, t_: ld.derivatives(t_, order)
        per_member_t = jnp.ndim(t) > 0
        if self.batch_params and jax.tree.leaves(leader):
            return jnp.moveaxis(jax.vmap(derivs, in_axes=(0, 0 if per_member_t else None))(leader, t), 0, -1)
        if per_member_t:
            return jnp.moveaxis(jax.vmap(lambda t_: derivs(leader, t_))(t), 0, -1)
        return derivs(leader, t)

    def at_agents(self, z0):
        """A leader's value ``(n_x,)`` or ``(n_x, B)`` against ``(n_x, N[, B])``;
        per agent already (``(n_x, N)``, a delayed leader of one team): itself."""
        if not self.batch:
            return z0[:, None] if z0.ndim == 1 else z0
        return z0[:, None, None] if z0.ndim == 1 else z0[:, None, :]

    def consensus(self, graph, z, z0, heard=None):
        """``Σ_j A_ij (z_i − z_j) + b_i (z_i − z0)`` of component-major ``z``
        (``(n_x, N[, B])``), Eqs. (9)-(10); ``heard`` (what a sampled controller
        received: ``Σ_j A_ij m_ij`` over the copies ``m_ij`` of ``z_j`` that
        agent ``i`` last received, spec section 10) in place of ``A z``. The
        one implementation of the sums over neighbours: continuous, sampled,
        delayed and lossy alike."""
        a, b = graph.adjacency, graph.leader_access
        deg = jnp.sum(a, -1)
        if self.batch_params:  # (B, N, N), (B, N)
            deg, b = deg.T, b.T
            adj = lambda z_: jnp.einsum("bij,cjb->cib", a, z_)
        elif self.batch:  # one (N, N) x (N, B) product per component
            deg, b = deg[:, None], b[:, None]
            adj = lambda z_: jnp.stack([a @ z_[c] for c in range(z_.shape[0])])
        else:
            adj = lambda z_: z_ @ a.T
        az = adj(z) if heard is None else heard
        return deg * z - az + b * (z - self.at_agents(z0))

    def per_agent(self, robot, fn, *args):
        """``fn(model, *args)`` on component-major arrays: the model's methods
        and the laws take every agent at once; a :class:`MixedTeam` runs each
        model on its agents, taken along the agent axis
        (:func:`mrmjax.robots.team.by_group`)."""
        if not isinstance(robot, MixedTeam):
            return fn(robot, *args)
        return by_group(robot, fn, args, axis=self.agent_axis)


def consensus_error(graph, z: jax.Array, z0: jax.Array) -> jax.Array:
    """``Σ_j A_ij (z_i − z_j) + b_i (z_i − z0)`` for every agent, ``(H z − b z0)_i``,
    of agent-first ``z`` (N, d) against the leader's ``z0`` (d,):
    :meth:`Layout.consensus` on the transposed arrays."""
    return Layout().consensus(graph, z.T, z0).T
