"""Mixed teams (spec section 9): agents with different robot models that
share the task dimension.

A :class:`MixedTeam` stands where a robot model stands in
:class:`~mrmjax.Params` (static). The team's parameter arrays are as wide as
its widest model, ``a_k`` (N, max n_k) and ``a_d`` (N, max n_d); each agent
uses the first ``n_k``, ``n_d`` entries of its row, and its regressors have
zero columns for the rest, so the padding never moves (its rates are zero).
The generic pipeline runs each model once on its agents, taken along the
agent axis (:meth:`mrmjax.network._minor.Layout.per_agent`); :func:`per_agent` does the
same with one ``vmap`` per group for agent-first arrays. The team costs the
sum of its groups, not a padding to the largest.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax.robots._base import Robot, forward_dynamics


@dataclasses.dataclass(frozen=True)
class Padded:
    """``robot`` read through parameter vectors of widths ``n_k, n_d`` (at least
    its own): the first entries are its parameters, the rest are ignored, and
    its regressors get zero columns for them."""

    robot: Robot
    n_k: int
    n_d: int

    @property
    def n_q(self) -> int:
        return self.robot.n_q

    @property
    def n_x(self) -> int:
        return self.robot.n_x

    @property
    def name(self) -> str:
        return self.robot.name

    def _k(self, a_k):
        return a_k[: self.robot.n_k]

    def _d(self, a_d):
        return a_d[: self.robot.n_d]

    def _pad(self, y, width):
        """Zero columns up to ``width`` (axis 1; any trailing axes are the agents' and the batch's)."""
        if y.shape[1] >= width:
            return y
        return jnp.pad(y, ((0, 0), (0, width - y.shape[1])) + ((0, 0),) * (y.ndim - 2))

    def forward_kinematics(self, q, a_k):
        return self.robot.forward_kinematics(q, self._k(a_k))

    def jacobian(self, q, a_k):
        return self.robot.jacobian(q, self._k(a_k))

    def kinematic_regressor(self, q, qd):
        return self._pad(self.robot.kinematic_regressor(q, qd), self.n_k)

    def inertia(self, q, a_d):
        return self.robot.inertia(q, self._d(a_d))

    def coriolis(self, q, qd, a_d):
        return self.robot.coriolis(q, qd, self._d(a_d))

    def gravity_torque(self, q, a_d):
        return self.robot.gravity_torque(q, self._d(a_d))

    def dynamic_regressor(self, q, qd, qd_r, qdd_r):
        return self._pad(self.robot.dynamic_regressor(q, qd, qd_r, qdd_r), self.n_d)

    def forward_dynamics(self, q, qd, tau, a_d):
        return forward_dynamics(self.robot, q, qd, tau, self._d(a_d))


@dataclasses.dataclass(frozen=True)
class MixedTeam:
    """A team of robot models with one task dimension.

    Attributes:
      models: one robot model per group.
      agents: per group, its agents' (0-based) indices in the team, a tuple.
    """

    models: tuple
    agents: tuple

    def __post_init__(self):
        if len(self.models) != len(self.agents) or not self.models:
            raise ValueError("MixedTeam: give one tuple of agents per model, and at least one model")
        n_x = {m.n_x for m in self.models}
        n_q = {m.n_q for m in self.models}
        if len(n_x) > 1 or len(n_q) > 1:
            shown = ", ".join(f"{m.name}: n_q = {m.n_q}, n_x = {m.n_x}" for m in self.models)
            raise ValueError(f"MixedTeam: every model of a team must have the same task dimension n_x (and so, "
                             f"by Assumption 2, the same n_q); got {shown}")
        flat = sorted(i for g in self.agents for i in g)
        if flat != list(range(len(flat))):
            seen, dup = set(), None
            for i in (i for g in self.agents for i in g):
                dup = i if i in seen and dup is None else dup
                seen.add(i)
            what = (f"agent {dup + 1} is in two groups" if dup is not None else
                    f"agents {sorted(set(range(max(flat) + 1)) - set(flat))} (0-based) are in no group")
            raise ValueError(f"MixedTeam: every agent must be in exactly one group; {what}")

    @property
    def n_agents(self) -> int:
        return sum(len(g) for g in self.agents)

    @property
    def n_q(self) -> int:
        return self.models[0].n_q

    @property
    def n_x(self) -> int:
        return self.models[0].n_x

    @property
    def n_k(self) -> int:
        return max(m.n_k for m in self.models)

    @property
    def n_d(self) -> int:
        return max(m.n_d for m in self.models)

    @property
    def name(self) -> str:
        return "mixed(" + ", ".join(m.name for m in self.models) + ")"

    @property
    def groups(self) -> tuple:
        """``((Padded model, agent indices), ...)``: what :func:`per_agent` and
        :meth:`mrmjax.network._minor.Layout.per_agent` run."""
        return tuple((Padded(m, self.n_k, self.n_d), g) for m, g in zip(self.models, self.agents))

    def pad(self, rows, width: int) -> np.ndarray:
        """Rows of per-agent vectors (each its model's width) as one (N, width) array, zero-padded."""
        out = np.zeros((len(rows), width))
        for i, r in enumerate(rows):
            out[i, : len(r)] = r
        return out

    def model_of(self, agent: int):
        """The robot model of ``agent`` (0-based)."""
        return next(m for m, g in zip(self.models, self.agents) if agent in g)


def per_agent(robot, fn, *args):
    """``fn(robot, *one agent's args)`` over the team, agent axis first in
    ``args`` and in the result: one ``vmap``; for a :class:`MixedTeam` one
    ``vmap`` per group (:func:`by_group`)."""
    if not isinstance(robot, MixedTeam):
        return jax.vmap(lambda *a: fn(robot, *a))(*args)
    return by_group(robot, lambda m, *a: jax.vmap(lambda *b: fn(m, *b))(*a), args, axis=0)


def by_group(team: MixedTeam, fn, args, axis: int):
    """``fn(model, *its agents' args)`` once per group of ``team``, each arg's
    agents taken along ``axis`` (a contiguous group as a slice), the results
    concatenated along it and put back in the team's order."""
    outs, order = [], []
    for model, idx in team.groups:
        if list(idx) == list(range(idx[0], idx[-1] + 1)):
            rows = lambda a, i0=idx[0], i1=idx[-1] + 1: jax.lax.slice_in_dim(a, i0, i1, axis=axis % a.ndim)
        else:
            rows = lambda a, take=np.asarray(idx): jnp.take(a, take, axis=axis)
        outs.append(fn(model, *(rows(a) for a in args)))
        order += list(idx)
    inverse = np.argsort(order)
    put = (lambda a: a) if list(inverse) == list(range(len(order))) else (lambda a: jnp.take(a, inverse, axis=axis))
    return jax.tree.map(lambda *o: put(jnp.concatenate(o, axis=axis)), *outs)
