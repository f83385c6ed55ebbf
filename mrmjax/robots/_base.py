"""The small interface every robot model implements.

A robot model is a frozen, hashable dataclass (it is static under ``jit``); its
methods are pure functions of one agent's arrays, components first (``q``
``(n_q,)``, ``J`` ``(n_x, n_q)``), and must take any number of trailing axes
element-wise: the generic pipeline calls them once on every agent (and batch
member) at once, ``q`` ``(n_q, N)`` or ``(n_q, N, B)`` (:mod:`mrmjax.network._minor`);
other callers ``vmap`` them over agent-first arrays
(:func:`mrmjax.robots.team.per_agent`). Index components (``q[0]``) and build
results with :func:`mrmjax._scalar.array`, which broadcasts its
entries; ``sin``/``cos`` of joint angles through
:func:`mrmjax._scalar.sincos`. Parameters are explicit arguments, so the
same methods serve the true robot (plant) and the controller's estimates.
"""

from __future__ import annotations

from typing import Protocol

import jax


class Robot(Protocol):
    """One manipulator, linear in its kinematic and dynamic parameters.

    Attributes:
      n_q: joints. n_x: task-space dimension. n_k: kinematic parameters
      ``a_k``. n_d: dynamic parameters ``a_d``.
    """

    n_q: int
    n_x: int
    n_k: int
    n_d: int
    name: str

    def kinematic_params(self, body: dict) -> jax.Array:
        """``a_k`` from physical parameters (lengths, masses...)."""

    def dynamic_params(self, body: dict) -> jax.Array:
        """``a_d`` from physical parameters."""

    def forward_kinematics(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """Eq. (4): ``X = h(q; a_k)``, without the base offset."""

    def joint_positions(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """The arm's drawing points (P, n_x), without the base offset: the origin of
        every joint frame along the chain from the base, then the task point
        (the last row equals :meth:`forward_kinematics`)."""

    def jacobian(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """Eq. (5): ``J(q; a_k) = dh/dq``."""

    def kinematic_regressor(self, q: jax.Array, qd: jax.Array) -> jax.Array:
        """Eq. (6): ``J(q; a_k) qd = Y_k(q, qd) a_k``."""

    def inertia(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        """``M(q)`` of Eq. (1)."""

    def coriolis(self, q: jax.Array, qd: jax.Array, a_d: jax.Array) -> jax.Array:
        """``C(q, qd)`` of Eq. (1), the Christoffel form (Property 1 holds)."""

    def gravity_torque(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        """``G(q)`` of Eq. (1)."""

    def dynamic_regressor(
        self, q: jax.Array, qd: jax.Array, qd_r: jax.Array, qdd_r: jax.Array
    ) -> jax.Array:
        """Eq. (3): ``M qdd_r + C(q, qd) qd_r + G = Y_d(q, qd, qd_r, qdd_r) a_d``."""


def forward_dynamics(robot, q, qd, tau, a_d):
    """The plant, Eq. (1) with the TRUE parameters: ``q̈ = M⁻¹ (τ − C q̇ − G)``
    (the model's own ``forward_dynamics`` where it has one, e.g.
    :meth:`~mrmjax.robots.SerialArm.forward_dynamics`, the same to round-off)."""
    from mrmjax._linalg import matvec, solve

    if hasattr(robot, "forward_dynamics"):
        return robot.forward_dynamics(q, qd, tau, a_d)
    rhs = tau - matvec(robot.coriolis(q, qd, a_d), qd) - robot.gravity_torque(q, a_d)
    return solve(robot.inertia(q, a_d), rhs)
