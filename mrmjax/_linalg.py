"""Small dense algebra in closed form where the size is known (2×2), with a
general fallback, and the singularity-robust inverse of spec section 6.

Matrices and vectors here have their rows (and columns) as the LEADING axes
and any number of trailing axes, over which everything is element-wise
(the component-major layout of :mod:`mrmjax.network._minor`): ``a`` ``(n, m, ...)``,
``x`` ``(m, ...)``; except :func:`det` and :func:`sr_inverse`, which take one
matrix."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def det(a: jax.Array) -> jax.Array:
    if a.shape == (2, 2):
        return a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    return jnp.linalg.det(a)


def matvec(a: jax.Array, x: jax.Array) -> jax.Array:
    """``a x``: ``(a x)_i = Σ_k a_ik x_k`` over the leading axes, element-wise
    over the trailing ones (sums of products of entries: XLA's CPU reductions
    over a leading axis of 2 or 3 run several times slower, measured)."""
    from mrmjax._scalar import add

    n, m = a.shape[:2]
    return jnp.stack([add(*(a[i, k] * x[k] for k in range(m))) for i in range(n)])


def tmatvec(a: jax.Array, x: jax.Array) -> jax.Array:
    """``aᵀ x``: ``Σ_i a_ik x_i`` over the leading axes, element-wise over the trailing ones."""
    from mrmjax._scalar import add

    n, m = a.shape[:2]
    return jnp.stack([add(*(a[i, k] * x[i] for i in range(n))) for k in range(m)])


def solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a⁻¹ b`` for a square ``a`` (``(n, n, ...)``, ``b`` ``(n, ...)``): Cramer's
    rule for 2×2; larger ones must be symmetric positive definite (a mass
    matrix) and take ``L D Lᵀ`` (:func:`solve_spd_entries`)."""
    n = a.shape[0]
    if n == 2:
        d = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        return jnp.stack([a[1, 1] * b[0] - a[0, 1] * b[1], a[0, 0] * b[1] - a[1, 0] * b[0]]) / d
    rows = [[a[i, j] for j in range(n)] for i in range(n)]
    return jnp.stack(jnp.broadcast_arrays(*solve_spd_entries(rows, [b[i] for i in range(n)])))


def sr_inverse(j: jax.Array, w0: jax.Array, mu0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Singularity-robust inverse (spec section 6): ``Ĵᵀ (Ĵ Ĵᵀ + μ² I)⁻¹`` with
    ``μ² = μ0² (1 − (w / w0)²)`` for ``w < w0`` and ``μ = 0`` above, which is the
    exact ``Ĵ⁻¹`` there. ``w = √det(Ĵ Ĵᵀ)`` (= ``|det Ĵ|`` when square).

    One formula for both zones, so it is continuous at ``w = w0``, finite at
    ``w = 0`` and differentiable in every direction AD takes.

    Returns:
      ``(inverse, w)``.
    """
    jjt = j @ j.T
    w2 = det(jjt)
    mu2 = mu0**2 * jnp.maximum(0.0, 1.0 - w2 / w0**2)
    eye = jnp.eye(jjt.shape[0], dtype=j.dtype)
    inv = j.T @ solve(jjt + mu2 * eye, eye)
    # w is reported, never differentiated (sqrt' is infinite at a singularity).
    return inv, jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(w2, 0.0)))


def sr_solve(j: jax.Array, x: jax.Array, w0: jax.Array, mu0: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(Ĵᵀ (Ĵ Ĵᵀ + μ² I)⁻¹ x, w)``: :func:`sr_inverse` applied to ``x``, the same
    to round-off, in scalar code (every entry its own array, so a batch is
    element-wise instead of batched small ``dot_general`` and LU): ``Ĵ Ĵᵀ + μ² I``
    is symmetric positive definite (``μ > 0`` where ``Ĵ Ĵᵀ`` is singular), so
    :func:`solve_spd_entries`."""
    from mrmjax._scalar import add

    n_x, n_q = j.shape[:2]
    if n_x > 3:  # no scalar code: sr_inverse per matrix, over the trailing axes
        return _sr_solve_per_matrix(j, x, w0, mu0)
    rows = [[j[a, k] for k in range(n_q)] for a in range(n_x)]
    jjt = _gram_entries(rows)
    w2 = _w2_entries(rows, jjt)
    mu2 = mu0**2 * jnp.maximum(0.0, 1.0 - w2 / w0**2)
    a = [[jjt[r][c] + mu2 if r == c else jjt[r][c] for c in range(n_x)] for r in range(n_x)]
    y = solve_spd_entries(a, [x[i] for i in range(n_x)])
    out = jnp.stack([add(*(rows[c][i] * y[c] for c in range(n_x))) for i in range(n_q)])
    return out, jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(w2, 0.0)))


def manipulability(j: jax.Array) -> jax.Array:
    """``w = √det(Ĵ Ĵᵀ)`` (``|det Ĵ|`` when square) of :func:`sr_inverse`, for
    ``j`` ``(n_x, n_q, ...)`` with ``n_x ≤ 3``, never differentiated."""
    n_x, n_q = j.shape[:2]
    if n_x > 3:
        w2 = jnp.linalg.det(jnp.einsum("ak...,bk...->...ab", j, j))
    else:
        w2 = _w2_entries([[j[a, k] for k in range(n_q)] for a in range(n_x)])
    return jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(w2, 0.0)))


def _gram_entries(rows: list) -> list:
    """``Ĵ Ĵᵀ`` of a matrix given as rows of entries."""
    from mrmjax._scalar import add

    return [[add(*(ra[k] * rb[k] for k in range(len(ra)))) for rb in rows] for ra in rows]


def _w2_entries(rows: list, jjt: list | None = None):
    """``det(Ĵ Ĵᵀ)`` of a matrix given as rows of entries: ``det(Ĵ)²`` when
    square (no cancellation near a singularity)."""
    if len(rows) == len(rows[0]):
        d = _det_entries(rows)
        return d * d
    return _det_entries(_gram_entries(rows) if jjt is None else jjt)


def _sr_solve_per_matrix(j, x, w0, mu0):
    """:func:`sr_solve` by :func:`sr_inverse` on each ``(n_x, n_q)`` matrix,
    ``vmap``ped over the trailing axes of ``j`` and ``x`` (broadcast to each
    other); ``w0, mu0`` scalars or shaped like those axes."""
    trail = jnp.broadcast_shapes(j.shape[2:], x.shape[1:], jnp.shape(w0), jnp.shape(mu0))
    flat = lambda a, lead: jnp.moveaxis(jnp.broadcast_to(a, lead + trail).reshape(lead + (-1,)), -1, 0)

    def one(j_, x_, w0_, mu0_):
        inv, w = sr_inverse(j_, w0_, mu0_)
        return inv @ x_, w

    v, s = jax.vmap(one)(flat(j, j.shape[:2]), flat(x, x.shape[:1]), flat(w0, ()), flat(mu0, ()))
    return jnp.moveaxis(v, 0, -1).reshape(v.shape[1:] + trail), s.reshape(trail)


def _det_entries(m: list):
    """The determinant of a 1×1, 2×2 or 3×3 matrix of scalars (cofactors)."""
    if len(m) > 3:
        raise ValueError(f"_det_entries: {len(m)}×{len(m)} (cofactors for at most 3×3)")
    if len(m) == 1:
        return m[0][0]
    if len(m) == 2:
        return m[0][0] * m[1][1] - m[0][1] * m[1][0]
    return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))


def solve_spd_entries(m: list, b: list) -> list:
    """``m⁻¹ b`` for a small symmetric positive definite ``m`` given as lists of
    entries (``b`` a list): ``m = L D Lᵀ`` without pivoting, then the two
    triangular solves; entries may be Python floats (:mod:`mrmjax._scalar`).
    Only the lower triangle of ``m`` is read."""
    return _substitute(*_ldl(m), b)


def _ldl(m: list) -> tuple[list, list]:
    """``(L, 1/D)`` of ``m = L D Lᵀ`` (lists of entries, the lower triangle read)."""
    from mrmjax import _scalar as S

    n = len(m)
    low, d, inv_d = [[0.0] * n for _ in range(n)], [0.0] * n, [0.0] * n
    for j in range(n):
        d[j] = S.sub(m[j][j], S.add(*(S.mul(S.mul(low[j][k], low[j][k]), d[k]) for k in range(j))))
        inv_d[j] = 1.0 / d[j]
        for i in range(j + 1, n):
            s = S.sub(m[i][j], S.add(*(S.mul(S.mul(low[i][k], low[j][k]), d[k]) for k in range(j))))
            low[i][j] = S.mul(s, inv_d[j])
    return low, inv_d


def _substitute(low: list, inv_d: list, b: list) -> list:
    """``(L D Lᵀ)⁻¹ b`` from :func:`_ldl`'s factors: the two triangular solves."""
    from mrmjax import _scalar as S

    n = len(b)
    y = []
    for i in range(n):
        y.append(S.sub(b[i], S.add(*(S.mul(low[i][k], y[k]) for k in range(i)))))
    x = [0.0] * n
    for i in reversed(range(n)):
        x[i] = S.sub(S.mul(y[i], inv_d[i]), S.add(*(S.mul(low[k][i], x[k]) for k in range(i + 1, n))))
    return x


@jax.custom_jvp
def max_last(a):
    """``jnp.max`` over the last axis, its derivative at the argmax entry."""
    return jnp.max(a, axis=-1)


@max_last.defjvp
def _max_last_jvp(primals, tangents):
    # jnp.max's own derivative divides by the number of entries equal to the
    # maximum, which XLA can make 0 (an infinite gradient) by computing the
    # entries twice and rounding the copies differently (measured: controller
    # (43)'s peak-torque gradient at XLA's optimisation level 0). The entry at
    # argmax carries the whole derivative instead; the value is jnp.max's.
    (a,), (da,) = primals, tangents
    return max_last(a), jnp.take_along_axis(da, jnp.argmax(a, axis=-1, keepdims=True), axis=-1)[..., 0]


def fusion_barrier(t: jax.Array, xs):
    """``xs`` unchanged, through a ``lax.cond`` on ``t == t``.

    XLA cannot fold the predicate, so it materialises ``xs`` once instead of
    fusing (and recomputing) their producers into each consumer; if ``t`` is
    NaN the result is NaN, as everything would be then.
    ``jax.lax.optimization_barrier`` does not stop this fusion on the CPU
    (measured: no change). Under a ``vmap`` that batches ``t`` the ``cond``
    becomes a ``select``: still correct, no barrier. Differentiable.
    """
    return jax.lax.cond(t == t, lambda x: x, lambda x: jax.tree.map(lambda a: a * jnp.nan, x), xs)
