"""Arms at known base poses: a robot model seen from the team's world frame.

Each agent's arm stands at a known base position ``p_i`` and orientation
``R_i``; the task stays in one world frame (spec section 9, with the known
rotation applied):

    X_i = R_i h(q_i; a_k) + p_i,   J_i = R_i ∂h/∂q,   Y_k^world = R_i Y_k,

so ``J_i q̇ = R_i Y_k a_k`` keeps the linear parameterisation of Eq. (6). The
dynamics (``M``, ``C``, ``G``, ``Y_d``) are the arm's own and do not change:
the gravity vector of a model is read in its own base frame, so a rotation
must leave the task-frame gravity where it is (:func:`check_rotation`; a yaw
about a vertical axis always does).

:class:`Placed` is the one place the rotation is applied: the network hands
every law, and its own measurement, the model through it
(:func:`mrmjax.network._system._per`). A rotation is a parameter array
(``Params.base_rotation``), not static structure, so a team of arms facing
different ways stays one robot model and one compiled group.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax._linalg import matvec


def _rotate(r: jax.Array, v: jax.Array) -> jax.Array:
    """``R v`` for ``v`` ``(n_x, ...)``."""
    return matvec(r, v)


def _rotate_columns(r: jax.Array, m: jax.Array) -> jax.Array:
    """``R M`` for ``M`` ``(n_x, m, ...)``: every column rotated."""
    return jnp.stack([matvec(r, m[:, j]) for j in range(m.shape[1])], axis=1)


@dataclasses.dataclass(frozen=True)
class Placed:
    """``model`` at base rotation ``rotation`` (``(n_x, n_x, ...)``, component-major:
    rows and columns first, then the same trailing agent and batch axes as the
    arrays the methods take, or ``(n_x, n_x)`` for one agent). The kinematics
    are rotated into the world frame (``R h``, ``R J``, ``R Y_k``; the base
    offset ``p_i`` is the network's to add, as for any model); the dynamics are
    ``model``'s own."""

    model: Any
    rotation: jax.Array

    def __getattr__(self, name):
        # Everything a rotation leaves alone (n_q, n_x, n_k, n_d, name, and the
        # dynamics: M, C, G, Y_d, the plant) is the model's own.
        if name in ("model", "rotation") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.model, name)

    def forward_kinematics(self, q, a_k):
        """``R h(q; a_k)``: Eq. (4) in the world frame, without the base offset."""
        return _rotate(self.rotation, self.model.forward_kinematics(q, a_k))

    def joint_positions(self, q, a_k):
        """The drawing points (P, n_x), rotated: ``R`` times each of the model's."""
        pts = self.model.joint_positions(q, a_k)
        return jnp.stack([_rotate(self.rotation, pts[p]) for p in range(pts.shape[0])])

    def jacobian(self, q, a_k):
        """``R J(q; a_k)``: Eq. (5) in the world frame."""
        return _rotate_columns(self.rotation, self.model.jacobian(q, a_k))

    def kinematic_regressor(self, q, qd):
        """``R Y_k(q, q̇)``: Eq. (6) in the world frame, ``R J q̇ = (R Y_k) a_k``."""
        return _rotate_columns(self.rotation, self.model.kinematic_regressor(q, qd))



def placed(model, rotation):
    """``model`` seen through :class:`Placed` at ``rotation``; ``model`` itself for
    ``rotation = None`` (the identity: every result bit for bit the model's)."""
    return model if rotation is None else Placed(model, rotation)


# -- rotations from a scenario's angles, and their checks ---------------------------------
def rpy_matrix(rpy) -> np.ndarray:
    """``R = R_z(yaw) R_y(pitch) R_x(roll)`` of ``rpy`` ``(..., 3)`` (URDF's
    ``rpy``: fixed axes x, then y, then z): ``(..., 3, 3)``."""
    rpy = np.asarray(rpy, dtype=np.float64)
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    rows = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def yaw_matrix(yaw, n_x: int) -> np.ndarray:
    """The rotation by ``yaw`` ``(...)`` about the task's z axis: ``(..., 3, 3)``
    for a 3-D task, the planar ``(..., 2, 2)`` for a 2-D one."""
    yaw = np.asarray(yaw, dtype=np.float64)
    if n_x == 2:
        c, s = np.cos(yaw), np.sin(yaw)
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
    return rpy_matrix(np.stack([np.zeros_like(yaw), np.zeros_like(yaw), yaw], -1))


def task_gravity(model) -> np.ndarray:
    """The gravity vector a model's dynamics assume, in its task coordinates
    ``(n_x,)``: a serial arm's base-frame ``gravity`` (its projection onto the
    plane of motion for a planar chain); the paper's arm ``(0, −g)`` with gravity."""
    plane = getattr(model, "plane", None)
    g = getattr(model, "gravity", None)
    if isinstance(g, bool):  # PlanarTwoLink: gravity along −y of its plane, or none
        return np.array([0.0, -float(model.g) if g else 0.0])
    g = np.zeros(model.n_x) if g is None else np.asarray(g, dtype=np.float64)
    return g if plane is None else np.asarray(plane) @ g


class PoseError(ValueError):
    """A base rotation that the robot model cannot stand at."""


def check_rotation(robot, rotation, where: str = "base_rotation") -> None:
    """Raise :class:`PoseError` unless ``rotation`` ``(N, n_x, n_x)`` holds
    rotations (orthonormal, determinant +1) that leave every agent's gravity
    where its model has it (``R g = g``). A model's gravity is a fixed vector
    of its own frame; a roll or pitch with gravity on would tilt it, so it
    is refused (a yaw about the vertical, the usual placement, never is).
    ``robot``: a model, or a :class:`~mrmjax.robots.MixedTeam`."""
    from mrmjax.robots.team import MixedTeam

    r = np.asarray(rotation, dtype=np.float64)
    n_x = robot.n_x
    if r.ndim != 3 or r.shape[1:] != (n_x, n_x):
        raise PoseError(f"{where} must have shape (N, {n_x}, {n_x}) (one rotation per agent), got {r.shape}")
    eye = np.eye(n_x)
    bad = np.max(np.abs(np.einsum("nij,nkj->nik", r, r) - eye), axis=(1, 2)) > 1e-9
    bad |= np.linalg.det(r) < 0
    if np.any(bad):
        raise PoseError(f"{where}: agent {int(np.argmax(bad)) + 1}'s matrix is not a rotation "
                        "(orthonormal, determinant +1)")
    groups = zip(robot.models, robot.agents) if isinstance(robot, MixedTeam) else [(robot, range(len(r)))]
    for model, idx in groups:
        g = task_gravity(model)
        scale = max(float(np.linalg.norm(g)), 1e-300)
        for i in idx:
            if np.linalg.norm(r[i] @ g - g) > 1e-9 * scale:
                raise PoseError(
                    f"{where}: agent {i + 1}'s base rotation tilts gravity in its frame ({model.name}'s gravity "
                    f"{np.round(g, 6).tolist()} in its own frame would point along "
                    f"{np.round(r[i] @ g, 6).tolist()}), and the dynamics take a fixed gravity per model: "
                    "rotate the base only about the gravity axis (a yaw, for gravity along −z), or turn "
                    "gravity off")
