"""The two adaptive task-space controllers, for one agent (spec sections 4-5).

Every function here sees one agent's arrays, components first, or the
whole team's (and a batch's) in the component-major layout of
:mod:`mrmjax._minor` (``q`` ``(n_q, N, B)``): every product is over the
leading axes (:func:`mrmjax._linalg.matvec`) and element-wise over the
rest. The robot model is static.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mrmjax._linalg import matvec, solve, sr_solve, tmatvec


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


def modified_reference_acceleration(robot, gains, w0, mu0, q, qd, vhat, dvhat, ahat_k, dak, qd_mr, e, e_hat_dot):
    """Eq. (42): the right-hand side ``q̈_mr`` of the modified reference state.

    ``e_hat_dot = Σ_j a_ij (X̂̇_i − X̂̇_j)`` with ``X̂̇_i = Ĵ_i q̇_i`` and ``X̂̇_0 = Ẋ0``;
    ``dĴ/dt`` along ``(q̇, dâ_k/dt)`` by forward-mode AD.

    Returns:
      ``(q̈_mr, w)``.
    """
    jhat, djhat = jax.jvp(robot.jacobian, (q, ahat_k), (qd, dak))
    k5, k6 = gains.k5, gains.k6
    rhs = dvhat + k6 * vhat - k5 * e_hat_dot - matvec(djhat, qd_mr) - k5 * k6 * e
    qdd, w = sr_solve(jhat, rhs, w0, mu0)
    return qdd - k6 * qd_mr, w


def filtered_velocity_law(robot, gains, w0, mu0, q, qd, x, vhat, dvhat, ahat_k, ahat_d, z, wk, qd_mr, e, e_hat_dot):
    """Controller (43) with filters (40)-(41), reference (42) and adaptation (44).

    Filter realisation (spec section 5): ``dz/dt = λ1 (X − z)``, ``y = λ1 (X − z)``,
    ``dW/dt = λ1 (Y_k − W)``.

    Returns:
      ``(τ, dâ_k/dt, dâ_d/dt, dz/dt, dW/dt, q̈_mr, w)``.
    """
    lam = gains.lambda1
    y = lam * (x - z)
    dz = y
    dw = lam * (robot.kinematic_regressor(q, qd) - wk)
    dak = -gains.gamma3 * gains.gamma4 * tmatvec(wk, matvec(wk, ahat_k) - y)  # (44)
    qdd_mr, w = modified_reference_acceleration(robot, gains, w0, mu0, q, qd, vhat, dvhat, ahat_k, dak, qd_mr, e, e_hat_dot)
    r = qd - qd_mr
    yd = robot.dynamic_regressor(q, qd, qd_mr, qdd_mr)
    tau = matvec(yd, ahat_d) - gains.alpha * r  # (43)
    dad = -gains.gamma1 * tmatvec(yd, r)  # (44)
    return tau, dak, dad, dz, dw, qdd_mr, w


def forward_dynamics(robot, q, qd, tau, a_d):
    """The plant, Eq. (1) with the TRUE parameters: ``q̈ = M⁻¹ (τ − C q̇ − G)``
    (the model's own ``forward_dynamics`` where it has one, e.g.
    :meth:`~mrmjax.robots.SerialArm.forward_dynamics`, the same to round-off)."""
    if hasattr(robot, "forward_dynamics"):
        return robot.forward_dynamics(q, qd, tau, a_d)
    rhs = tau - matvec(robot.coriolis(q, qd, a_d), qd) - robot.gravity_torque(q, a_d)
    return solve(robot.inertia(q, a_d), rhs)


def saturate(tau: jax.Array, tau_max) -> jax.Array:
    """What the plant receives, ``clip(τ, −τ_max, τ_max)`` per joint (spec
    section 10); ``tau_max = None``: ``τ`` itself (no limits)."""
    return tau if tau_max is None else jnp.clip(tau, -tau_max, tau_max)
