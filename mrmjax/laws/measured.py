"""The adaptive task-space controller with measured task velocity,
Eqs. (26)-(30) (spec section 4), per agent, and the law
:class:`MeasuredVelocity` built from it.

Every function here sees one agent's arrays, components first, or the whole
team's (and a batch's) in the component-major layout (``q`` ``(n_q, N, B)``):
every product is over the leading axes (:func:`mrmjax._linalg.matvec`) and
element-wise over the rest. The robot model is static.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax

from mrmjax._linalg import matvec, sr_solve, tmatvec
from mrmjax.laws._base import Law, Out


def reference_velocity(robot, q, ahat_k, vhat, e, k4, w0, mu0):
    """Eq. (26): ``q̇_r = Ĵ⁻¹ (v̂ − k4 e)``, ``e = Σ_j a_ij (X_i − X_j)``, with the
    singularity-robust ``Ĵ⁻¹`` of spec section 6.

    Returns:
      ``(q̇_r, w)`` with ``w = |det Ĵ|``.
    """
    return sr_solve(robot.jacobian(q, ahat_k), vhat - k4 * e, w0, mu0)


def kinematic_update_measured(robot, q, qd, ahat_k, xdot, gamma2):
    """Eq. (30), second line: ``dâ_k/dt = −Γ2 Y_kᵀ (Ĵ q̇ − Ẋ)``, ``Ĵ q̇ = Y_k â_k`` (34)."""
    yk = robot.kinematic_regressor(q, qd)
    return -gamma2 * tmatvec(yk, matvec(yk, ahat_k) - xdot)


def measured_velocity_law(robot, gains, w0, mu0, q, qd, vhat, dvhat, ahat_k, ahat_d, e, de, xdot):
    """Controller (29) with adaptation (30).

    ``q̈_r`` (27) is the exact time derivative of ``q̇_r`` along
    ``(q̇, dâ_k/dt, dv̂/dt, ė)``, by forward-mode AD (spec section 4), so it stays
    consistent inside the damped zone where (27) with the damped inverse is not.

    Returns:
      ``(τ, dâ_k/dt, dâ_d/dt, w)``.
    """
    dak = kinematic_update_measured(robot, q, qd, ahat_k, xdot, gains.gamma2)

    def ref(q_, ak_, v_, e_):
        return reference_velocity(robot, q_, ak_, v_, e_, gains.k4, w0, mu0)

    qdr, qddr, w = jax.jvp(ref, (q, ahat_k, vhat, e), (qd, dak, dvhat, de), has_aux=True)
    r = qd - qdr  # (28)
    yd = robot.dynamic_regressor(q, qd, qdr, qddr)
    tau = matvec(yd, ahat_d) - gains.alpha * r  # (29)
    dad = -gains.gamma1 * tmatvec(yd, r)  # (30)
    return tau, dak, dad, w


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AdaptiveState:
    """The estimates per agent: ``ahat_d`` ``(n_d, ...)`` and ``ahat_k`` ``(n_k, ...)``."""

    ahat_d: jax.Array
    ahat_k: jax.Array


@dataclasses.dataclass(frozen=True)
class MeasuredVelocity(Law):
    """Controller (29) with adaptation (30): it broadcasts ``X`` and ``Ẋ``
    (whose sums are ``e`` and ``ė``), measures ``Ẋ``, and reads the leader-velocity
    estimate ``v`` and its derivative ``dv`` from the estimator feeding it."""

    name: ClassVar[str] = "c29"
    label: ClassVar[str] = "controller (29)"
    gain_names: ClassVar[tuple] = ("k4", "alpha", "gamma1", "gamma2")
    default_gains: ClassVar[dict] = {"k4": 5.0, "alpha": 20.0, "gamma1": 3.0, "gamma2": 0.05}
    messages: ClassVar[dict] = {"X": 0, "Xd": 1}
    reads: ClassVar[tuple] = ("q", "qd", "X", "Xd")
    needs: ClassVar[tuple] = ("v", "dv")
    initial: ClassVar[tuple] = ("ahat_k", "ahat_d")
    records: ClassVar[tuple] = ("ahat_d", "ahat_k")

    def init(self, model, gains, given, inputs, shared):
        return AdaptiveState(ahat_d=given["ahat_d"], ahat_k=given["ahat_k"])

    def message_values(self, model, gains, inputs, state):
        return {"X": inputs.x, "Xd": inputs.xd}

    def rates(self, model, gains, inputs, state, shared):
        tau, dak, dad, w = measured_velocity_law(model, gains, shared.w0, shared.mu0, inputs.q, inputs.qd,
                                                 inputs.upstream["v"], inputs.upstream["dv"], state.ahat_k,
                                                 state.ahat_d, inputs.sums["X"], inputs.sums["Xd"], inputs.xd)
        return Out(rates=AdaptiveState(ahat_d=dad, ahat_k=dak), tau=tau, w=w)
