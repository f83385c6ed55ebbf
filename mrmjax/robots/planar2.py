"""The planar two-link arm of the paper's Fig. 7 (spec section 2)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mrmjax._scalar import array as _array, sincos

#: Physical parameters of one arm and the paper's values (Section 4).
BODY_KEYS = ("l1", "l2", "m1", "m2", "lg1", "lg2")
PAPER_BODY = {"l1": 1.0, "l2": 1.2, "m1": 1.0, "m2": 1.0, "lg1": 0.5, "lg2": 0.6}
STANDARD_GRAVITY = 9.81


@dataclasses.dataclass(frozen=True)
class PlanarTwoLink:
    """Two revolute joints in a vertical (or horizontal) plane, point masses at
    the link centres ``lg1, lg2``.

    ``a_k = [l1, l2]``; ``a_d = [θ1, θ2, θ3]`` (+ ``[θ4, θ5]`` with gravity), with
    ``θ1 = m1 lg1² + m2 (l1² + lg2²)``, ``θ2 = m2 l1 lg2``, ``θ3 = m2 lg2²``,
    ``θ4 = (m1 lg1 + m2 l1) g``, ``θ5 = m2 lg2 g``.

    Attributes:
      gravity: whether ``G(q)`` is modelled (the paper has it off). Static: it
        fixes the length of ``a_d``.
      g: gravitational acceleration used by :meth:`dynamic_params`.
    """

    gravity: bool = False
    g: float = STANDARD_GRAVITY
    name: str = "planar2"
    n_q: int = 2
    n_x: int = 2
    n_k: int = 2

    @property
    def n_d(self) -> int:
        return 5 if self.gravity else 3

    # -- parameters -----------------------------------------------------------
    def kinematic_params(self, body: dict) -> jax.Array:
        return jnp.stack([jnp.asarray(body["l1"]), jnp.asarray(body["l2"])], -1)

    def dynamic_params(self, body: dict) -> jax.Array:
        l1, m1, m2 = body["l1"], body["m1"], body["m2"]
        lg1, lg2 = body["lg1"], body["lg2"]
        theta = [m1 * lg1**2 + m2 * (l1**2 + lg2**2), m2 * l1 * lg2, m2 * lg2**2]
        if self.gravity:
            theta += [(m1 * lg1 + m2 * l1) * self.g, m2 * lg2 * self.g]
        return jnp.stack([jnp.asarray(x) for x in theta], -1)

    # -- kinematics, Eqs. (4)-(6) ------------------------------------------------
    def forward_kinematics(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        (s1, c1), (s12, c12) = sincos(q[0]), sincos(q[0] + q[1])
        return _array([a_k[0] * c1 + a_k[1] * c12, a_k[0] * s1 + a_k[1] * s12], q.dtype)

    def joint_positions(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """(3, 2): shoulder (the origin), elbow, end effector."""
        s1, c1 = sincos(q[0])
        elbow = a_k[0] * jnp.stack([c1, s1])
        return jnp.stack([jnp.zeros_like(elbow), elbow, self.forward_kinematics(q, a_k)])

    def jacobian(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        (s1, c1), (s12, c12) = sincos(q[0]), sincos(q[0] + q[1])
        l1, l2 = a_k[0], a_k[1]
        return _array([
            [-l1 * s1 - l2 * s12, -l2 * s12],
            [l1 * c1 + l2 * c12, l2 * c12],
        ], q.dtype)

    def kinematic_regressor(self, q: jax.Array, qd: jax.Array) -> jax.Array:
        (s1, c1), (s12, c12) = sincos(q[0]), sincos(q[0] + q[1])
        w12 = qd[0] + qd[1]
        return _array([[-s1 * qd[0], -s12 * w12], [c1 * qd[0], c12 * w12]], q.dtype)

    # -- dynamics, Eqs. (1) and (3) ---------------------------------------------
    def inertia(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        c2 = sincos(q[1])[1]
        t1, t2, t3 = a_d[0], a_d[1], a_d[2]
        return _array([[t1 + 2 * t2 * c2, t3 + t2 * c2], [t3 + t2 * c2, t3]], q.dtype)

    def coriolis(self, q: jax.Array, qd: jax.Array, a_d: jax.Array) -> jax.Array:
        h = a_d[1] * sincos(q[1])[0]
        return _array([[-h * qd[1], -h * (qd[0] + qd[1])], [h * qd[0], 0.0]], q.dtype)

    def gravity_torque(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        if not self.gravity:
            return jnp.zeros_like(q)
        c1, c12 = sincos(q[0])[1], sincos(q[0] + q[1])[1]
        return _array([a_d[3] * c1 + a_d[4] * c12, a_d[4] * c12], q.dtype)

    def dynamic_regressor(
        self, q: jax.Array, qd: jax.Array, qd_r: jax.Array, qdd_r: jax.Array
    ) -> jax.Array:
        s2, c2 = sincos(q[1])
        zero = 0.0
        rows = [
            [qdd_r[0], c2 * (2 * qdd_r[0] + qdd_r[1]) - s2 * (qd[1] * qd_r[0] + (qd[0] + qd[1]) * qd_r[1]), qdd_r[1]],
            [zero, c2 * qdd_r[0] + s2 * qd[0] * qd_r[0], qdd_r[0] + qdd_r[1]],
        ]
        if self.gravity:
            c1, c12 = sincos(q[0])[1], sincos(q[0] + q[1])[1]
            rows[0] += [c1, c12]
            rows[1] += [zero, c12]
        return _array(rows, q.dtype)
