"""The ``cheah2006`` baseline (spec section 12): adaptive Jacobian tracking
(Cheah, Liu & Slotine 2006), every arm informed of the leader's ``X0, Ẋ0,
Ẍ0``, no consensus term and no message, measured task velocity.

Per agent (the layout of :mod:`mrmjax.laws.measured`: components first):

- ``ΔX = X − X0``, ``ẋ_r = Ẋ0 − a ΔX``, ``q̇_r = Ĵ⁻¹ ẋ_r`` (the
  singularity-robust inverse of spec section 6), ``s = q̇ − q̇_r``;
- ``q̈_r`` the exact time derivative of ``q̇_r`` along ``(q̇, dâ_k/dt, Ẋ, Ẋ0,
  Ẍ0)`` by forward-mode AD (``X`` moves with the measured ``Ẋ``, ``X0`` with
  ``Ẋ0``, ``Ẋ0`` with ``Ẍ0``), so it stays consistent in the damped zone;
- ``τ = −Ĵᵀ (K_v (Ĵ q̇ − Ẋ0) + K_p ΔX) + Y_d(q, q̇, q̇_r, q̈_r) â_d``;
- ``dâ_d/dt = −L_d Y_dᵀ s``, ``dâ_k/dt = +L_k Y_kᵀ(q, q̇) (K_p + a K_v) ΔX``.

Gains ``a, kp, kv, gamma_d (L_d), gamma_k (L_k)``. With the true parameters,
``V = ½ sᵀ M s + ½ ã_dᵀ L_d⁻¹ ã_d + ½ ã_kᵀ L_k⁻¹ ã_k + ½ (K_p + a K_v) |ΔX|²``
has ``dV/dt = −K_v |Ĵ q̇ − Ẋ0|² − a K_p |ΔX|²`` where the inverse is exact
(tests/test_baselines.py checks it along a rollout).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax

from mrmjax._linalg import matvec, sr_solve, tmatvec
from mrmjax.laws._base import Law, Out
from mrmjax.laws.measured import AdaptiveState


def adaptive_jacobian_law(robot, gains, w0, mu0, q, qd, x, xd, ahat_k, ahat_d, x0, xd0, xdd0):
    """The torque and adaptation of Cheah, Liu & Slotine (2006) for one agent
    (or the component-major team).

    Returns:
      ``(τ, dâ_k/dt, dâ_d/dt, w)`` with ``w = |det Ĵ|``.
    """
    a, kp, kv = gains.a, gains.kp, gains.kv
    dx = x - x0
    yk = robot.kinematic_regressor(q, qd)
    dak = gains.gamma_k * (kp + a * kv) * tmatvec(yk, dx)

    def ref(q_, ak_, x_, x0_, xd0_):
        return sr_solve(robot.jacobian(q_, ak_), xd0_ - a * (x_ - x0_), w0, mu0)

    qdr, qddr, w = jax.jvp(ref, (q, ahat_k, x, x0, xd0), (qd, dak, xd, xd0, xdd0), has_aux=True)
    s = qd - qdr
    jhat = robot.jacobian(q, ahat_k)
    yd = robot.dynamic_regressor(q, qd, qdr, qddr)
    tau = -tmatvec(jhat, kv * (matvec(jhat, qd) - xd0) + kp * dx) + matvec(yd, ahat_d)
    dad = -gains.gamma_d * tmatvec(yd, s)
    return tau, dak, dad, w


@dataclasses.dataclass(frozen=True)
class AdaptiveJacobian(Law):
    """The ``cheah2006`` baseline: informed adaptive Jacobian tracking, no
    messages; its state is the estimates ``ahat_d, ahat_k``."""

    name: ClassVar[str] = "cheah2006"
    label: ClassVar[str] = "adaptive Jacobian tracking (Cheah et al. 2006)"
    gain_names: ClassVar[tuple] = ("a", "kp", "kv", "gamma_d", "gamma_k")
    # Defaults from 5 s runs on sim2's arms and Table 1 start (examples/cheah2006.toml): with gamma_k = 0.05
    # agent 1's kinematic estimate collapses to 0 within 1 s (its update is driven by the 1.8 m position
    # error, (kp + a kv) ΔX) and it stalls 1.05 m off; 0.001 with kp = 40 gives 0.035 m at 5 s.
    default_gains: ClassVar[dict] = {"a": 2.0, "kp": 40.0, "kv": 10.0, "gamma_d": 3.0, "gamma_k": 0.001}
    reads: ClassVar[tuple] = ("q", "qd", "X", "Xd")
    informed: ClassVar[bool] = True
    initial: ClassVar[tuple] = ("ahat_k", "ahat_d")
    records: ClassVar[tuple] = ("ahat_d", "ahat_k")

    def init(self, model, gains, given, inputs, shared):
        return AdaptiveState(ahat_d=given["ahat_d"], ahat_k=given["ahat_k"])

    def rates(self, model, gains, inputs, state, shared):
        x0, xd0, xdd0 = shared.leader
        tau, dak, dad, w = adaptive_jacobian_law(model, gains, shared.w0, shared.mu0, inputs.q, inputs.qd, inputs.x,
                                                 inputs.xd, state.ahat_k, state.ahat_d, x0, xd0, xdd0)
        return Out(rates=AdaptiveState(ahat_d=dad, ahat_k=dak), tau=tau, w=w)
