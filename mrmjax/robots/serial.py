"""Any fully actuated serial arm with revolute joints (spec section 9).

A description (a DH table, :mod:`mrmjax.robots.urdf`) becomes a :class:`SerialArm`
once, at load time, with every check made there. The model is static Python
data (nested tuples) walked at trace time, so the traced program is flat, and
one set of functions serves every arm:

- kinematics ``p(q; a_k) = p_0(q) + Σ_k R_k(q) t_k``: ``a_k`` are the chain's
  structurally non-zero translations on which ``J`` depends (DH ``a_i, d_i``,
  URDF joint-origin ``xyz`` components, the tool offset); the rotations are
  known, so ``J q̇ = Y_k a_k`` and ``Y_k = ∂(J q̇)/∂a_k`` exactly (Eq. (6)).
  Translations ``J`` does not see (before the first joint, or along every
  joint axis before them) are known constants ``p_0``.
- dynamics, linear in the inertial parameters ``π`` (10 per link about the link
  frame's origin, ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_xz, I_yy, I_yz, I_zz]``,
  then optional rotor inertias ``I_a`` and viscous frictions ``F_v`` per joint):
  ``M(q) = Σ_b J_bᵀ Λ_b J_b``, ``G = ∂U/∂q``, ``C`` in the Christoffel form
  built from ``∂M/∂q`` (Property 1), and ``Y_d = ∂/∂a_d [M q̈_r + C q̇_r + G]``
  (Eq. (3)). All are linear in ``π``: with link b's velocity ``V_b = Σ_k q̇_k C_bk``
  (link-frame Jacobian columns), ``uᵀ M w = Σ_b φ(V_b(u), V_b(w))·π_b`` for one
  bilinear ``φ``, and every term is a contraction of the columns, their
  derivative along q̇ (and q̇_r) and their partials ``∂/∂q_i`` (forward-mode AD of
  the chain): ``Y_d`` is exact (Property 2), with no nested AD.
- the model is scalar code (:mod:`mrmjax._scalar`): lists of values
  (one agent's scalars, or every agent's and batch member's ``(N, B)``
  arrays in the component-major layout of :mod:`mrmjax.network._minor`), the
  description's numbers as Python constants, so structural zeros fold at
  trace time and the whole team is element-wise throughout.
- the controller's ``a_d`` are base (minimal) parameters ``β = K π`` by default
  (:func:`base_parameters`), or any user map ``K`` whose rows span the
  identifiable space; the dynamics are evaluated at ``π = P β`` with ``K P = I``,
  which gives the same ``M q̈ + C q̇ + G`` as the full ``π`` for every motion.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax._linalg import matvec, solve_spd_entries
from mrmjax import _scalar as S

#: Per-link inertial parameter names, in the order of spec section 9.
INERTIAL_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Ixz", "Iyy", "Iyz", "Izz")


class ModelError(ValueError):
    """A robot description that cannot be simulated as written."""


# -- static structure ------------------------------------------------------------
# ops, walked in order from the base:
#   ("fixed", R, slots, t_nominal): p += R_cur t; R_cur = R_cur R. ``slots`` has one
#       entry per component: an index into a_k, or -1 (a constant: zero, or a
#       translation J does not see; its value is t_nominal's).
#   ("joint", axis, offset, i): R_cur = R_cur Rot(axis, q_i + offset).
#   ("body", b): the frame of link b (the one joint b moves) is (R_cur, p).
# The task point is p after the last op.


def _tup(a) -> tuple:
    a = np.asarray(a, dtype=float)
    return tuple(_tup(x) for x in a) if a.ndim > 1 else tuple(float(x) for x in a)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def inertial_params(mass: float, com, inertia_com) -> np.ndarray:
    """``π = [m, m c, I_xx, I_xy, I_xz, I_yy, I_yz, I_zz]`` about the frame origin,
    ``I = I_c + m S(c)ᵀ S(c)`` (spec section 9), from the mass, the centre of mass
    ``c`` and the 3×3 inertia ``I_c`` about it, both in the link frame."""
    c = np.asarray(com, float)
    i_o = np.asarray(inertia_com, float) + mass * _skew(c).T @ _skew(c)
    return np.array([mass, *(mass * c), i_o[0, 0], i_o[0, 1], i_o[0, 2], i_o[1, 1], i_o[1, 2], i_o[2, 2]])


def check_inertia(mass: float, inertia_com, where: str, *, allow_point_mass: bool) -> None:
    """Raise :class:`ModelError` for a mass ≤ 0, or an inertia about the centre
    of mass that is not symmetric positive definite or breaks the triangle
    inequality (``I_1 + I_2 ≥ I_3`` for the principal moments)."""
    if not mass > 0:
        raise ModelError(f"{where}: mass = {mass} must be > 0 (every moving link needs mass; "
                         "drop a massless link or merge it into its parent with a fixed joint)")
    i_c = np.asarray(inertia_com, float)
    if allow_point_mass and not np.any(i_c):
        return
    if not np.allclose(i_c, i_c.T):
        raise ModelError(f"{where}: the inertia tensor is not symmetric")
    ev = np.linalg.eigvalsh(i_c)
    tol = 1e-12 * max(1.0, float(np.max(np.abs(ev))))
    if ev[0] <= 0:
        raise ModelError(f"{where}: the inertia tensor about the centre of mass is not positive definite "
                         f"(principal moments {ev.tolist()}); give ixx, iyy, izz > 0 and small products")
    if ev[0] + ev[1] < ev[2] - tol:
        raise ModelError(f"{where}: the principal moments {ev.tolist()} break the triangle inequality "
                         "I1 + I2 ≥ I3, so no mass distribution has them")


@dataclasses.dataclass(frozen=True)
class SerialArm:
    """A serial arm with revolute joints; implements :class:`mrmjax.robots.Robot`.

    Build one with :func:`mrmjax.robots.from_dh` or :func:`mrmjax.robots.from_urdf`,
    not by hand. Frozen and hashable (static under ``jit``): every array is a
    nested tuple of floats.

    Attributes:
      name: where it came from (for messages).
      ops: the chain (see the module source).
      n_q, n_x, n_k, n_d: joints, task dimension (2 planar, 3 spatial), ``a_k``
        and ``a_d`` lengths.
      plane: for a planar chain the 2×3 projection onto the plane of motion
        (``X = E p``); ``None`` for a spatial one.
      gravity: the gravity vector in the base frame.
      armature, friction: whether ``π`` has rotor inertias / viscous frictions.
      k_names, pi_names, d_names: names of the entries of ``a_k``, ``π``, ``a_d``.
      base_map, param_map: ``K`` (n_d × n_π) and ``P`` (n_π × n_d), ``K P = I``,
        ``a_d = K π``; the identity for the full ``π``.
      k_nominal, pi_nominal: the description's ``a_k`` and ``π``.
    """

    name: str
    ops: tuple
    n_q: int
    n_x: int
    n_k: int
    n_d: int
    plane: tuple | None
    gravity: tuple
    armature: bool
    friction: bool
    k_names: tuple
    pi_names: tuple
    d_names: tuple
    base_map: tuple
    param_map: tuple
    k_nominal: tuple
    pi_nominal: tuple

    @property
    def n_pi(self) -> int:
        return len(self.pi_names)

    # -- parameters -----------------------------------------------------------------
    def nominal_params(self) -> tuple[jax.Array, jax.Array]:
        """The description's true ``(a_k, a_d)``, ``a_d = K π``."""
        return jnp.asarray(self.k_nominal), jnp.asarray(np.asarray(self.base_map) @ np.asarray(self.pi_nominal))

    def kinematic_params(self, body: dict) -> jax.Array:
        """``body["a_k"]`` if given, else the description's ``a_k``."""
        return jnp.asarray(body.get("a_k", self.k_nominal))

    def dynamic_params(self, body: dict) -> jax.Array:
        """``body["a_d"]`` if given, else the description's ``a_d = K π``."""
        return jnp.asarray(body["a_d"]) if "a_d" in body else self.nominal_params()[1]

    def full_params(self, a_d: jax.Array) -> jax.Array:
        """``π = P a_d`` (the inertial parameters the dynamics are evaluated at)."""
        return jnp.tensordot(jnp.asarray(np.asarray(self.param_map), jnp.result_type(a_d)), a_d, axes=1)

    # -- kinematics, Eqs. (4)-(6) ------------------------------------------------------
    def _chain(self, qs, translation):
        """``(p, bodies, joints)`` as values (:mod:`mrmjax._scalar`): the task
        point, each link's ``(R, o)`` and each joint's world ``(axis, position)``, all
        in the base frame, for joint angles ``qs`` (a list) and ``translation(op)``
        (three values per fixed op)."""
        rot = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
        p = [0.0, 0.0, 0.0]
        bodies, joints = [], []
        for op in self.ops:
            if op[0] == "fixed":
                p = S.vadd(p, S.matvec(rot, translation(op)))
                rot = S.matmul(rot, [[S.const(x) for x in row] for row in op[1]])
            elif op[0] == "joint":
                axis = [S.const(x) for x in op[1]]
                joints.append((S.matvec(rot, axis), p))
                angle = qs[op[3]] + op[2] if op[2] != 0.0 else qs[op[3]]
                rot = S.matmul(rot, S.rotation(axis, angle))
            else:
                bodies.append((rot, p))
        return p, bodies, joints

    def _t_param(self, a_k):
        ak = [a_k[s] for s in range(self.n_k)]
        return lambda op: [ak[s] if s >= 0 else S.const(op[3][c]) for c, s in enumerate(op[2])]

    def _project(self, v):
        """``v`` (values) as the task's: itself (spatial) or ``E v`` (planar)."""
        return v if self.plane is None else [S.dot([S.const(x) for x in row], v) for row in self.plane]

    def tool_position(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """The tool point ``p(q; a_k)`` in the base frame (3-D, planar or not)."""
        return S.array(self._chain(self._qs(q), self._t_param(a_k))[0], q.dtype)

    def forward_kinematics(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """Eq. (4): ``X = p`` (spatial) or ``X = E p`` (planar)."""
        return S.array(self._project(self._chain(self._qs(q), self._t_param(a_k))[0]), q.dtype)

    def joint_positions(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """The drawing points (P, n_x): the base origin (only when the first joint
        is away from it), every joint's origin, the tool point; projected when planar."""
        p, _, joints = self._chain(self._qs(q), self._t_param(a_k))
        first = next(i for i, op in enumerate(self.ops) if op[0] == "joint")
        offset = any(op[0] == "fixed" and any(op[3]) for op in self.ops[:first])
        pts = [[0.0, 0.0, 0.0]] * offset + [pk for _, pk in joints] + [p]
        return S.array([self._project(x) for x in pts], q.dtype)

    def jacobian(self, q: jax.Array, a_k: jax.Array) -> jax.Array:
        """Eq. (5): ``J = ∂X/∂q``, geometrically: column k is ``z_k × (p − p_k)``
        (joint k's base-frame axis ``z_k`` through ``p_k``), projected when planar."""
        p, _, joints = self._chain(self._qs(q), self._t_param(a_k))
        cols = [self._project(S.cross(z, S.vsub(p, pk))) for z, pk in joints]
        return S.array([list(r) for r in zip(*cols)], q.dtype)

    def kinematic_regressor(self, q: jax.Array, qd: jax.Array) -> jax.Array:
        """Eq. (6): ``Y_k = ∂(J q̇)/∂a_k``, exact (``J q̇`` is linear in ``a_k``): the
        translation ``a_s`` (component c of a fixed op with base-frame rotation ``R``
        before it) moves the tool relative to every joint before it, so its column is
        ``ω × R e_c``, ``ω = Σ q̇_k z_k`` over those joints (projected when planar)."""
        qs, qds = self._qs(q), self._qs(qd)
        rot = [[1.0 if i == j else 0.0 for j in range(3)] for i in range(3)]
        omega = [0.0, 0.0, 0.0]
        cols = [None] * self.n_k
        for op in self.ops:
            if op[0] == "fixed":
                for c, s in enumerate(op[2]):
                    if s >= 0:
                        cols[s] = self._project(S.cross(omega, [row[c] for row in rot]))
                rot = S.matmul(rot, [[S.const(x) for x in row] for row in op[1]])
            elif op[0] == "joint":
                axis = [S.const(x) for x in op[1]]
                omega = S.vadd(omega, S.scale(qds[op[3]], S.matvec(rot, axis)))
                angle = qs[op[3]] + op[2] if op[2] != 0.0 else qs[op[3]]
                rot = S.matmul(rot, S.rotation(axis, angle))
        return S.array([list(r) for r in zip(*cols)], q.dtype)

    # -- dynamics, Eqs. (1) and (3) --------------------------------------------------
    # Everything is linear in π. Link b's kinetic energy is ½ Vᵀ Λ_b(π_b) V, V = (v, ω)
    # of its frame's origin in link coordinates, V = Σ_k q̇_k C_bk with the link-frame
    # Jacobian columns C_bk (k ≤ b); so uᵀ M w = Σ_b φ(V_b(u), V_b(w))·π_b with the
    # symmetric bilinear φ of :func:`_bilinear`. M, C (Christoffel), G and Y_π are
    # contractions of the columns, their derivative along q̇ (and q̇_r) and their
    # partials ∂/∂q_i (forward-mode AD of the scalar chain, _scalar.jvp): no
    # (n, n, n_π) basis and no nested AD. All of it is scalar code (mrmjax._scalar).
    def _nominal(self, op):
        return [S.const(x) for x in op[3]]

    def _columns(self, qs, first: int = 0):
        """Per link ``b ≥ first``: ``(g_b, [C_bk for k ≤ b])``, ``g_b = R_bᵀ g`` and
        ``C_bk = (R_bᵀ (z_k × (o_b − p_k)), R_bᵀ z_k)`` (link-frame columns of the
        geometric Jacobian of the frame's origin)."""
        _, bodies, joints = self._chain(qs, self._nominal)
        g = [S.const(x) for x in self.gravity]
        out = []
        for b in range(first, self.n_q):
            rot, o = bodies[b]
            cols = [(S.tmatvec(rot, S.cross(z, S.vsub(o, pk))), S.tmatvec(rot, z)) for z, pk in joints[:b + 1]]
            out.append((S.tmatvec(rot, g), cols))
        return out

    def _kinematics(self, q, directions=()):
        """``(cols, tangents, partials)``: :meth:`_columns` at ``q``, their derivatives
        along each of ``directions`` (joint-space vectors), and ``partials[i]`` their
        ``∂/∂q_i`` (``0.0`` for links before ``i``, which ``q_i`` does not move)."""
        qs = self._qs(q)
        cols = self._columns(qs)
        tangents = [S.jvp(self._columns, (qs,), (self._qs(d),))[1] for d in directions]
        partials = []
        for i in range(self.n_q):
            f = lambda qi, i=i: self._columns(qs[:i] + [qi] + qs[i + 1:], first=i)
            _, d = S.jvp(f, (qs[i],), (jnp.ones_like(qs[i]),))
            zero = jax.tree.map(lambda _: 0.0, cols[:i])
            partials.append(zero + d)
        return cols, tangents, partials

    @staticmethod
    def _velocity(cols_b, u):
        """``V_b(u) = Σ_k u_k C_bk``: ``(v, ω)`` of link b for joint rates ``u``."""
        return (S.lin(u, [c[0] for c in cols_b]), S.lin(u, [c[1] for c in cols_b]))

    def _pi(self, a_d):
        """``π = P a_d`` as values (entries that P fixes to zero are constants)."""
        ad = [a_d[d] for d in range(a_d.shape[0])]
        return [S.add(*(S.mul(S.const(c), x) for c, x in zip(row, ad))) for row in self.param_map]

    def _qs(self, x):
        return [x[i] for i in range(self.n_q)]

    def _rows_dot(self, rows, pi):
        return [S.dot(r, pi) for r in rows]

    def _link_rows(self, per_link):
        """Rows of ``n_π`` values from per-row, per-link 10-vectors (``None``: zero)."""
        extra = (self.armature + self.friction) * self.n_q
        return [sum((list(v) if v is not None else [0.0] * 10 for v in row), []) + [0.0] * extra
                for row in per_link]

    def _gravity_rows(self, cols):
        """``G_p`` as rows: ``∂U/∂q_i = −Σ_{b ≥ i} [m_b g_b·v_bi + h_b·(g_b × ω_bi)]``
        (``U = −Σ_b gᵀ(m o_b + R_b h_b)``, link frames)."""
        n = self.n_q
        rows = []
        for i in range(n):
            row = []
            for b in range(n):
                if b < i:
                    row.append(None)
                    continue
                g_b, cb = cols[b]
                v, w = cb[i]
                row.append([S.neg(S.dot(g_b, v)), *(S.neg(x) for x in S.cross(g_b, w))] + [0.0] * 6)
            rows.append(row)
        return self._link_rows(rows)

    def _regressor_rows(self, q, qd, qd_r, qdd_r):
        """``Y_π`` (n lists of ``n_π`` values): row i is
        ``φ(e_i, q̈_r) + ½[∂_q̇ φ(e_i, q̇_r) + ∂_q̇r φ(e_i, q̇) − ∂_i φ(q̇, q̇_r)] + G_p,i (+ F_v, I_a)``,
        the Christoffel ``C(q, q̇) q̇_r`` of spec section 9 written with the bilinear φ."""
        n = self.n_q
        cols, (t_qd, t_qdr), parts = self._kinematics(q, (qd, qd_r))
        qd_, qdr_, qddr_ = self._qs(qd), self._qs(qd_r), self._qs(qdd_r)
        vel = lambda c, b, u: self._velocity(c[b][1], u)
        # What does not depend on the row, once per link (a smaller program to compile).
        v_qd, v_qdr = [vel(cols, b, qd_) for b in range(n)], [vel(cols, b, qdr_) for b in range(n)]
        w1 = [_vpair_add(vel(cols, b, qddr_), _vpair_half(vel(t_qd, b, qdr_)), _vpair_half(vel(t_qdr, b, qd_)))
              for b in range(n)]
        rows = []
        for i in range(n):
            row = [None] * i
            for b in range(i, n):
                a2 = _vpair_sub(t_qd[b][1][i], vel(parts[i], b, qd_))
                a3 = _vpair_sub(t_qdr[b][1][i], vel(parts[i], b, qdr_))
                terms = [_bilinear(cols[b][1][i], w1[b]), _bilinear(a2, v_qdr[b]), _bilinear(a3, v_qd[b])]
                row.append([S.add(x, S.mul(0.5, S.add(y, z))) for x, y, z in zip(*terms)])
            rows.append(row)
        y = [[S.add(a, g) for a, g in zip(r, gr)] for r, gr in zip(self._link_rows(rows), self._gravity_rows(cols))]
        off = 10 * n
        if self.armature:
            for i in range(n):
                y[i][off + i] = qddr_[i]
            off += n
        if self.friction:
            for i in range(n):
                y[i][off + i] = qdr_[i]
        return y

    def _mass_rows(self, cols, pi):
        """``M(q; π)`` as rows: ``M_ij = Σ_{b ≥ i, j} C_biᵀ Λ_b C_bj (+ δ_ij I_a,j)``."""
        n = self.n_q
        lam = [_momentum(pi[10 * b: 10 * b + 10]) for b in range(n)]
        m = [[0.0] * n for _ in range(n)]
        for i in range(n):
            for j in range(i, n):
                m[i][j] = S.add(*(_pair_dot(cols[b][1][i], lam[b](cols[b][1][j])) for b in range(j, n)))
                m[j][i] = m[i][j]
            if self.armature:
                m[i][i] = S.add(m[i][i], pi[10 * n + i])
        return m

    def _bias(self, q, qd, pi, cols=None, t_qd=None, parts=None):
        """``C(q, q̇) q̇ + G(q) (+ F_v q̇)``: ``(C q̇)_i = Σ_b [(∂_q̇ C_bi − ∂_i V_b(q̇))ᵀ Λ_b V_b(q̇)
        + C_biᵀ Λ_b ∂_q̇ V_b(q̇)]``, ``G = G_p π``."""
        n = self.n_q
        qd_ = self._qs(qd)
        lam = [_momentum(pi[10 * b: 10 * b + 10]) for b in range(n)]
        f_v = [lam[b](self._velocity(cols[b][1], qd_)) for b in range(n)]  # Λ_b V_b(q̇)
        f_dv = [lam[b](self._velocity(t_qd[b][1], qd_)) for b in range(n)]  # Λ_b ∂_q̇ V_b(q̇)
        out = []
        for i in range(n):
            terms = []
            for b in range(i, n):
                a = _vpair_sub(t_qd[b][1][i], self._velocity(parts[i][b][1], qd_))
                terms += [_pair_dot(a, f_v[b]), _pair_dot(cols[b][1][i], f_dv[b])]
            out.append(S.add(*terms))
        grav = self._rows_dot(self._gravity_rows(cols), pi)
        out = [S.add(c, g) for c, g in zip(out, grav)]
        if self.friction:
            fv = pi[self.n_pi - n:]
            out = [S.add(c, S.mul(f, x)) for c, f, x in zip(out, fv, qd_)]
        return out

    def inertia(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        """``M(q)`` of Eq. (1) at ``π = P a_d``."""
        return S.array(self._mass_rows(self._columns(self._qs(q)), self._pi(a_d)), q.dtype)

    def christoffel(self, q: jax.Array, qd: jax.Array, a_d: jax.Array) -> jax.Array:
        """``C(q, q̇)``, ``C_ij = Σ_k Γ_ijk q̇_k``, ``Γ_ijk = ½(∂_k M_ij + ∂_j M_ik − ∂_i M_jk)``:
        ``Ṁ − 2C`` is skew (Property 1). Column j is ``C e_j = ½[Ṁ e_j + (∂_j M) q̇ − ∇_q(q̇ᵀ M e_j)]``."""
        n = self.n_q
        cols, (t_qd,), parts = self._kinematics(q, (qd,))
        pi = self._pi(a_d)
        lam = [_momentum(pi[10 * b: 10 * b + 10]) for b in range(n)]
        qd_ = self._qs(qd)
        zero = ([0.0] * 3, [0.0] * 3)
        col = lambda c, b, k: c[b][1][k] if k <= b else zero
        v = [self._velocity(cols[b][1], qd_) for b in range(n)]
        dv = [[self._velocity(parts[k][b][1], qd_) for b in range(n)] for k in range(n)]  # ∂_k V_b(q̇)
        lam_c = [[lam[b](col(cols, b, k)) for k in range(n)] for b in range(n)]  # Λ_b C_bk
        lam_v = [lam[b](v[b]) for b in range(n)]
        c = [[0.0] * n for _ in range(n)]
        for i in range(n):
            for j in range(n):
                terms = []
                for b in range(max(i, j), n):
                    # Ṁ_ij, e_iᵀ(∂_j M) q̇, −∂_i(q̇ᵀ M e_j) (Λ_b symmetric)
                    terms += [_pair_dot(col(t_qd, b, i), lam_c[b][j]), _pair_dot(col(t_qd, b, j), lam_c[b][i]),
                              _pair_dot(col(parts[j], b, i), lam_v[b]), _pair_dot(dv[j][b], lam_c[b][i]),
                              S.neg(_pair_dot(dv[i][b], lam_c[b][j])), S.neg(_pair_dot(col(parts[i], b, j), lam_v[b]))]
                c[i][j] = S.mul(0.5, S.add(*terms))
        return S.array(c, q.dtype)

    def coriolis(self, q: jax.Array, qd: jax.Array, a_d: jax.Array) -> jax.Array:
        """The velocity term of Eq. (1): :meth:`christoffel`, plus ``diag(F_v)``
        with viscous friction (then ``Ṁ − 2(C + F_v)`` is skew minus ``2F_v ≥ 0``,
        which keeps the passivity the proofs use)."""
        c = self.christoffel(q, qd, a_d)
        if not self.friction:
            return c
        fv = self.full_params(a_d)[self.n_pi - self.n_q:]  # (n_q, ...): diag(F_v) over the leading axes
        return c + jnp.eye(self.n_q, dtype=c.dtype).reshape((self.n_q, self.n_q) + (1,) * (fv.ndim - 1)) * fv[None]

    def gravity_torque(self, q: jax.Array, a_d: jax.Array) -> jax.Array:
        """``G(q) = ∂U/∂q``, ``U = −Σ_b m_b gᵀ p_cb(q)``."""
        cols = self._columns(self._qs(q))
        return S.array(self._rows_dot(self._gravity_rows(cols), self._pi(a_d)), q.dtype)

    def forward_dynamics(self, q: jax.Array, qd: jax.Array, tau: jax.Array, a_d: jax.Array) -> jax.Array:
        """The plant, Eq. (1): ``q̈ = M⁻¹ (τ − C q̇ − G (− F_v q̇))``, ``M`` by ``L D Lᵀ``
        (symmetric positive definite), all in scalar code."""
        cols, (t_qd,), parts = self._kinematics(q, (qd,))
        pi = self._pi(a_d)
        rhs = [S.sub(t, b) for t, b in zip(self._qs(tau), self._bias(q, qd, pi, cols, t_qd, parts))]
        return S.array(solve_spd_entries(self._mass_rows(cols, pi), rhs), q.dtype)

    def inverse_dynamics(self, q, qd, qd_r, qdd_r, pi):
        """``M q̈_r + C(q, q̇) q̇_r (+ F_v q̇_r) + G`` at full parameters ``π``."""
        return matvec(self.full_regressor(q, qd, qd_r, qdd_r), pi)

    def full_regressor(self, q, qd, qd_r, qdd_r) -> jax.Array:
        """``Y_π`` with ``Y_π π`` = :meth:`inverse_dynamics` (n_q × n_π)."""
        return S.array(self._regressor_rows(q, qd, qd_r, qdd_r), q.dtype)

    def dynamic_regressor(self, q: jax.Array, qd: jax.Array, qd_r: jax.Array, qdd_r: jax.Array) -> jax.Array:
        """Eq. (3): ``Y_d = ∂/∂a_d [M q̈_r + C(q, q̇) q̇_r + G] = Y_π P`` (exact: the
        bracket is linear in ``π = P a_d``; Property 2)."""
        y = self._regressor_rows(q, qd, qd_r, qdd_r)
        p_cols = list(zip(*self.param_map))
        return S.array([[S.dot(row, [S.const(c) for c in pc]) for pc in p_cols] for row in y], q.dtype)


# -- the bilinear form of the kinetic energy (values: mrmjax._scalar) ----------------
def _bilinear(x, y):
    """``φ(X, Y)`` (10 values) with ``Xᵀ Λ(π_b) Y = φ·π_b`` for link velocities
    ``X = (v_x, ω_x)``, ``Y``: ``[v_x·v_y, v_y × ω_x + v_x × ω_y, sym(ω_x ω_yᵀ)]``
    in the order of :data:`INERTIAL_NAMES` (symmetric in X, Y)."""
    (vx, wx), (vy, wy) = x, y
    h = S.vadd(S.cross(vy, wx), S.cross(vx, wy))
    sym = lambda i, j: S.mul(wx[i], wy[i]) if i == j else S.add(S.mul(wx[i], wy[j]), S.mul(wx[j], wy[i]))
    return [S.dot(vx, vy), *h, sym(0, 0), sym(0, 1), sym(0, 2), sym(1, 1), sym(1, 2), sym(2, 2)]


def _momentum(pi_b):
    """``Y ↦ Λ(π_b) Y = (m v + ω × h, I ω + h × v)`` for one link's 10 parameters."""
    m, h, (ixx, ixy, ixz, iyy, iyz, izz) = pi_b[0], pi_b[1:4], pi_b[4:10]
    inertia = [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]

    def apply(y):
        v, w = y
        return (S.vadd(S.scale(m, v), S.cross(w, h)), S.vadd(S.matvec(inertia, w), S.cross(h, v)))
    return apply


def _pair_dot(x, f):
    return S.add(S.dot(x[0], f[0]), S.dot(x[1], f[1]))


def _vpair_add(*xs):
    return (S.vadd(*(x[0] for x in xs)), S.vadd(*(x[1] for x in xs)))


def _vpair_sub(x, y):
    return (S.vsub(x[0], y[0]), S.vsub(x[1], y[1]))


def _vpair_half(x):
    return (S.scale(0.5, x[0]), S.scale(0.5, x[1]))


# -- building --------------------------------------------------------------------------
def _depends_on_q(ops, upto: int, v) -> bool:
    """Whether ``R(q) v`` (``R`` the rotation reached after ``ops[:upto]``) changes
    with ``q``: walking back, ``v`` must be parallel to every joint axis."""
    v = np.asarray(v, float)
    for op in reversed(ops[:upto]):
        if op[0] == "fixed":
            v = np.asarray(op[1]) @ v
        elif op[0] == "joint" and np.linalg.norm(np.cross(np.asarray(op[1]), v)) > 1e-12 * np.linalg.norm(v):
            return True
    return False


def _world_axis(ops, i: int):
    """The base-frame axis of the joint at ``ops[i]`` if it is the same for
    every ``q``, else None."""
    if _depends_on_q(ops, i, ops[i][1]):
        return None
    v = np.asarray(ops[i][1], float)
    for op in reversed(ops[:i]):
        if op[0] == "fixed":
            v = np.asarray(op[1]) @ v
    return v / np.linalg.norm(v)


def _plane(ops) -> np.ndarray | None:
    """``E`` (2×3) if every joint axis is the same fixed direction ``n`` in the
    base frame (a planar chain: the tool moves in a plane ⟂ n); x, y when n ∥ z."""
    axes = [_world_axis(ops, i) for i, op in enumerate(ops) if op[0] == "joint"]
    if any(a is None for a in axes):
        return None
    n = axes[0]
    if any(np.linalg.norm(np.cross(n, a)) > 1e-9 for a in axes[1:]):
        return None
    if np.linalg.norm(np.cross(n, [0.0, 0.0, 1.0])) < 1e-12:
        return np.eye(3)[:2]
    e1 = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = e1 - (e1 @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1)])


def build(name: str, chain: list, bodies: list, tool, gravity, *, armature=None, friction=None,
          parameters: str = "base", base_map=None, known_zeros: bool = False, n_samples: int = 200,
          rtol: float = 1e-10, where: str | None = None) -> SerialArm:
    """A :class:`SerialArm` from a chain description (used by the parsers).

    Args:
      chain: ``[("fixed", R, t, label) | ("joint", axis, offset, label) | ("body",)]``
        from the base; one ``"body"`` after each joint (and its fixed transforms)
        marks the frame of that joint's link.
      bodies: per link ``π_b`` (10, about its frame's origin).
      tool: the tool point in the last link's frame (a translation, parameters too).
      armature, friction: per joint ``I_a``, ``F_v`` values, or None (not modelled).
      parameters: ``"base"`` (numerical base set) or ``"full"`` (all of ``π``);
        ignored when ``base_map`` (a ``K``, n_β × n_π) is given.
      known_zeros: the entries of ``π`` that are zero in the description are
        known, not parameters (a point mass on a link's axis has no ``m c_y``);
        the base set and a ``base_map`` then concern the other entries only.
    """
    where = where or name
    ops, k_names, k_nominal = [], [], []
    n_q = 0
    for item in list(chain) + [("fixed", np.eye(3), tool, "tool")]:
        if item[0] == "fixed":
            _, rot, t, label = item
            t = np.asarray(t, float)
            ops.append(("fixed", _tup(rot), None, _tup(t)))
        elif item[0] == "joint":
            _, axis, offset, label = item
            axis = np.asarray(axis, float)
            ops.append(("joint", _tup(axis / np.linalg.norm(axis)), float(offset), n_q))
            n_q += 1
        else:
            ops.append(("body", n_q - 1))
    plane = _plane(ops)
    labels = [it[3] for it in list(chain) + [("fixed", None, None, "tool")] if it[0] == "fixed"]
    # Translation slots: a parameter where non-zero and J depends on it.
    fixed_i = 0
    for i, op in enumerate(ops):
        if op[0] != "fixed":
            continue
        slots = []
        for c in range(3):
            e = np.eye(3)[c]
            if op[3][c] != 0.0 and _depends_on_q(ops, i, e):
                slots.append(len(k_names))
                label = labels[fixed_i]
                k_names.append(label[c] if isinstance(label, tuple) else f"{label}.{'xyz'[c]}")
                k_nominal.append(op[3][c])
            else:
                slots.append(-1)
        ops[i] = ("fixed", op[1], tuple(slots), op[3])
        fixed_i += 1
    n_x = 3 if plane is None else 2
    if n_q != n_x:
        kind = "planar" if plane is not None else "spatial"
        raise ModelError(f"{where}: {n_q} joints but a {kind} task of dimension {n_x}; the controllers need a "
                         f"square Jacobian (Assumption 2, n_q = n_x). Redundant or under-actuated arms are not "
                         f"offered (the redundant extension of spec section 9 is not implemented)")
    if not k_names:
        raise ModelError(f"{where}: the tool point does not move with the joints")

    pi_names, pi_nominal = [], []
    for b, pi_b in enumerate(bodies):
        pi_names += [f"link{b + 1}.{s}" for s in INERTIAL_NAMES]
        pi_nominal += list(np.asarray(pi_b, float))
    for values, label in ((armature, "Ia"), (friction, "Fv")):
        if values is not None:
            pi_names += [f"joint{j + 1}.{label}" for j in range(n_q)]
            pi_nominal += [float(v) for v in values]
    eye = np.eye(len(pi_names))
    arm = SerialArm(name=name, ops=tuple(ops), n_q=n_q, n_x=n_x, n_k=len(k_names), n_d=len(pi_names),
                    plane=None if plane is None else _tup(plane), gravity=_tup(gravity),
                    armature=armature is not None, friction=friction is not None, k_names=tuple(k_names),
                    pi_names=tuple(pi_names), d_names=tuple(pi_names), base_map=_tup(eye), param_map=_tup(eye),
                    k_nominal=tuple(float(x) for x in k_nominal), pi_nominal=tuple(pi_nominal))
    if parameters not in ("base", "full"):
        raise ModelError(f"{where}: parameters = {parameters!r}; use 'base' (the minimal set) or 'full'")
    free = np.asarray(pi_nominal) != 0.0 if known_zeros else np.ones(arm.n_pi, bool)
    if base_map is not None:
        k = _base_map_matrix(base_map, arm.pi_names, where)
        if k.ndim != 2 or k.shape[1] != arm.n_pi:
            raise ModelError(f"{where}: base_map must be a matrix with {arm.n_pi} columns (one per inertial "
                             f"parameter: {', '.join(arm.pi_names)}), got shape {k.shape}")
    elif parameters == "full":
        if not known_zeros:
            return arm
        k = eye[free]
    if base_map is None and parameters == "base":
        w = stacked_regressor(arm, n_samples)[:, free]
        k_free, p_free, names = base_parameters(w, [n for n, f in zip(pi_names, free) if f], rtol=rtol)
    else:
        k_free = k[:, free]
        if base_map is not None:
            check_base_map(stacked_regressor(arm, n_samples)[:, free], k_free, where, rtol=rtol)
        p_free = np.linalg.pinv(k_free)
        names = tuple(f"beta{i + 1}" for i in range(k.shape[0])) if base_map is not None else tuple(
            n for n, f in zip(pi_names, free) if f)
    k, p = np.zeros((k_free.shape[0], arm.n_pi)), np.zeros((arm.n_pi, k_free.shape[0]))
    k[:, free], p[free] = k_free, p_free
    return dataclasses.replace(arm, n_d=k.shape[0], d_names=tuple(names), base_map=_tup(k), param_map=_tup(p))


def _base_map_matrix(rows, pi_names, where) -> np.ndarray:
    """``K`` from rows that are either ``n_π`` numbers or ``{parameter name: coefficient}``."""
    if isinstance(rows, np.ndarray) or not any(isinstance(r, dict) for r in rows):
        return np.asarray(rows, float)
    k = np.zeros((len(rows), len(pi_names)))
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise ModelError(f"{where}: base_map row {i + 1}: give every row as numbers or every row as a table")
        for name, coef in row.items():
            if name not in pi_names:
                raise ModelError(f"{where}: base_map row {i + 1} names {name!r}, not an inertial parameter; "
                                 f"they are {', '.join(pi_names)}")
            k[i, pi_names.index(name)] = float(coef)
    return k


# -- base parameters ------------------------------------------------------------------
def stacked_regressor(arm: SerialArm, n_samples: int = 200, seed: int = 0) -> np.ndarray:
    """``Y_π`` at ``n_samples`` random ``(q, q̇, q̇_r, q̈_r)``, stacked ((n_samples·n_q) × n_π)."""
    return _stacked(arm, n_samples, seed).copy()


@functools.lru_cache(maxsize=32)
def _stacked(arm, n_samples, seed):
    # Eager (op by op under vmap), not jitted: the regressor of a 3-DOF arm is
    # thousands of scalar operations, which XLA takes longer to compile than
    # eager dispatch takes to evaluate the 200 samples (docs/testing.md).
    # Memoised per equal (hashable) description, as the jitted program was.
    rng = np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n_samples, arm.n_q))
    rest = [rng.normal(size=(n_samples, arm.n_q)) for _ in range(3)]
    y = jax.vmap(arm.full_regressor)(jnp.asarray(q), *(jnp.asarray(r) for r in rest))
    return np.asarray(y).reshape(-1, arm.n_pi)


def pivoted_qr(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Householder QR with column pivoting, ``W[:, perm] = Q R``; returns ``(R, perm)``
    (|R_kk| non-increasing). Eager numpy, load time only."""
    a = np.array(w, float)
    m, n = a.shape
    perm = np.arange(n)
    for k in range(min(m, n)):
        j = k + int(np.argmax(np.sum(a[k:, k:] ** 2, axis=0)))
        a[:, [k, j]], perm[[k, j]] = a[:, [j, k]], perm[[j, k]]
        x = a[k:, k]
        norm = np.linalg.norm(x)
        if norm == 0.0:
            break
        v = x.copy()
        v[0] += np.copysign(norm, x[0])
        v /= np.linalg.norm(v)
        a[k:, k:] -= 2.0 * np.outer(v, v @ a[k:, k:])
        a[k + 1:, k] = 0.0
    return np.triu(a[:min(m, n)]), perm


def base_parameters(w: np.ndarray, pi_names: Sequence[str], *, rtol: float = 1e-10):
    """The base (minimal) parameters of a stacked regressor ``W`` (spec section 9).

    Pivoted QR: the first ``r`` pivot columns are independent (``|R_kk| > rtol
    |R_11|``), the others ``W_2 = W_1 B`` with ``B = R_11⁻¹ R_12``, so
    ``W π = W_1 (π_1 + B π_2)``: ``β = K π``, ``K[:, perm] = [I, B]``, and
    ``P`` (``π = P β``) puts ``β`` in the pivot entries, ``K P = I``.

    Returns:
      ``(K, P, names)``, names of the pivot parameters each β is led by.
    """
    r_mat, perm = pivoted_qr(w)
    d = np.abs(np.diag(r_mat))
    rank = int(np.sum(d > rtol * d[0]))
    b = np.linalg.solve(r_mat[:rank, :rank], r_mat[:rank, rank:])
    b[np.abs(b) < 1e-12 * max(1.0, np.max(np.abs(b), initial=0.0))] = 0.0
    n = w.shape[1]
    k = np.zeros((rank, n))
    k[:, perm[:rank]] = np.eye(rank)
    k[:, perm[rank:]] = b
    p = np.zeros((n, rank))
    p[perm[:rank], :] = np.eye(rank)
    return k, p, tuple(pi_names[i] for i in perm[:rank])


def check_base_map(w: np.ndarray, k: np.ndarray, where: str, *, rtol: float = 1e-10) -> None:
    """Raise :class:`ModelError` unless the rows of ``K`` are independent and span
    exactly the identifiable space (the row space of ``W``): then ``W = W P K``
    for ``P = K⁺`` and ``β = K π`` are coordinates of what the motion identifies."""
    sv_w = np.linalg.svd(w, compute_uv=False)
    rank = int(np.sum(sv_w > rtol * sv_w[0]))
    sv_k = np.linalg.svd(k, compute_uv=False)
    if k.shape[0] != rank or sv_k[-1] <= rtol * sv_k[0]:
        raise ModelError(f"{where}: base_map has {k.shape[0]} rows of rank {int(np.sum(sv_k > rtol * sv_k[0]))}; "
                         f"the identifiable space has dimension {rank}: give {rank} independent rows")
    resid = np.linalg.norm(w - w @ np.linalg.pinv(k) @ k) / np.linalg.norm(w)
    if resid > 1e-8:
        raise ModelError(f"{where}: the rows of base_map do not span the identifiable parameter space "
                         f"(relative residual {resid:.2e}); each row must be a combination the dynamics "
                         f"actually depend on (see mrmjax.robots.base_parameters for one such set)")


# -- DH tables ------------------------------------------------------------------------
def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


DH_KEYS = ("a", "alpha", "d", "theta", "joint", "mass", "com", "inertia", "armature", "damping")


def _inertia_matrix(v, where):
    a = np.asarray(v, float)
    if a.shape == (3, 3):
        return a
    if a.shape == (6,):  # [ixx, ixy, ixz, iyy, iyz, izz]
        xx, xy, xz, yy, yz, zz = a
        return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
    raise ModelError(f"{where}: inertia must be [ixx, ixy, ixz, iyy, iyz, izz] or 3×3, got shape {a.shape}")


def from_dh(table: Sequence[dict], *, convention: str = "standard", tool=(0.0, 0.0, 0.0),
            gravity=(0.0, 0.0, -9.81), armature: bool = False, friction: bool = False,
            parameters: str = "base", base_map=None, known_zeros: bool = False, name: str = "dh") -> SerialArm:
    """A serial arm from a Denavit–Hartenberg table, one dict per joint.

    Row keys: ``a, alpha, d, theta`` (the joint's offset; default 0),
    ``joint = "revolute"`` (prismatic joints are rejected), ``mass``, ``com`` (3,
    in the link frame), ``inertia`` about the centre of mass (``[ixx, ixy, ixz,
    iyy, iyz, izz]`` or 3×3; default 0: a point mass), ``armature``, ``damping``.

    Conventions: ``"standard"`` (link frame i at the end of link i,
    ``Rz(q+θ) Tz(d) Tx(a) Rx(α)``) or ``"modified"`` (Craig; frame i on joint i,
    ``Rx(α_{i-1}) Tx(a_{i-1}) Rz(q+θ) Tz(d)``; the row holds ``α_{i-1}, a_{i-1}``).
    ``tool`` is the task point in the last link's frame; ``gravity`` the base-frame
    vector. ``armature``/``friction``: model rotor inertias / viscous frictions
    (values from the rows' ``armature``/``damping``, default 0). ``parameters``,
    ``base_map``, ``known_zeros``: what ``a_d`` is (:func:`build`).
    """
    if convention not in ("standard", "modified"):
        raise ModelError(f"{name}: convention = {convention!r}; use 'standard' or 'modified'")
    if len(table) == 0:
        raise ModelError(f"{name}: the DH table is empty")
    chain, bodies = [], []
    for i, row in enumerate(table):
        where = f"{name}: row {i + 1}"
        if not isinstance(row, dict):
            raise ModelError(f"{where}: each row must be a table with keys a, alpha, d, theta, mass, com, inertia")
        extra = set(row) - set(DH_KEYS)
        if extra:
            raise ModelError(f"{where}: unknown key {sorted(extra)[0]!r}; known keys: {', '.join(DH_KEYS)}")
        joint = row.get("joint", "revolute")
        if joint != "revolute":
            raise ModelError(f"{where}: joint = {joint!r}; only revolute joints are supported "
                             f"(prismatic joints are not: the task parameterisation assumes rotations)")
        if "mass" not in row:
            raise ModelError(f"{where}: mass is missing (the link's mass, > 0)")
        a, alpha, d, theta = (float(row.get(k, 0.0)) for k in ("a", "alpha", "d", "theta"))
        i_c = _inertia_matrix(row.get("inertia", np.zeros(6)), where)
        check_inertia(float(row["mass"]), i_c, where, allow_point_mass=True)
        com = np.asarray(row.get("com", (0.0, 0.0, 0.0)), float)
        if com.shape != (3,):
            raise ModelError(f"{where}: com must have 3 entries, got {com.tolist()}")
        bodies.append(inertial_params(float(row["mass"]), com, i_c))
        if convention == "standard":
            names = (f"a{i + 1}", "", f"d{i + 1}")
            chain += [("joint", (0, 0, 1), theta, f"q{i + 1}"), ("fixed", _rx(alpha), (a, 0.0, d), names), ("body",)]
        else:
            chain += [("fixed", _rx(alpha), (a, 0.0, 0.0), (f"a{i + 1}", "", "")),
                      ("fixed", np.eye(3), (0.0, 0.0, d), ("", "", f"d{i + 1}")),
                      ("joint", (0, 0, 1), theta, f"q{i + 1}"), ("body",)]
    ia = [float(r.get("armature", 0.0)) for r in table] if armature else None
    fv = [float(r.get("damping", 0.0)) for r in table] if friction else None
    return build(name, chain, bodies, tool, gravity, armature=ia, friction=fv, parameters=parameters,
                 base_map=base_map, known_zeros=known_zeros)
