"""Scalar arithmetic with structural zeros, at trace time: the layout of the
general serial-arm model (:mod:`mrmjax.robots.serial`).

A value is either a Python ``float`` (a constant the description fixes: an
entry of a fixed rotation, a known translation, a zero) or a scalar JAX array
(one agent's; ``(N, B)`` in the component-major layout of
:mod:`mrmjax.network._minor`, ``(B, N)`` under a caller's ``vmap``). Vectors are lists of
values and matrices lists of rows, so a traced program holds only the
element-wise products the chain structurally needs: a product with a
constant zero is never emitted, a product with ±1 is a copy or a negation,
and constants fold in Python. Under ``vmap`` every operation is element-wise
over the batch (structure of arrays), never a batched 3×3 ``dot_general``
whose minor dimensions of 2 or 3 defeat vectorisation (docs/performance.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

#: Constants of a description below this magnitude are zeros (``cos(π/2)``
#: of a DH twist is 6e-17, not 0).
TINY = 1e-15


def const(x) -> float:
    """A description's number as a constant, ``0.0`` when below :data:`TINY`."""
    x = float(x)
    return 0.0 if abs(x) < TINY else x


def is_const(x) -> bool:
    return isinstance(x, float)


def mul(a, b):
    if is_const(a):
        if a == 0.0:
            return 0.0
        if a == 1.0:
            return b
        if a == -1.0:
            return -b
    if is_const(b):
        if b == 0.0:
            return 0.0
        if b == 1.0:
            return a
        if b == -1.0:
            return -a
    return a * b


def add(*xs):
    terms = [x for x in xs if not (is_const(x) and x == 0.0)]
    if not terms:
        return 0.0
    out = terms[0]
    for x in terms[1:]:
        out = out + x
    return out


def neg(a):
    return -a


def sub(a, b):
    return add(a, neg(b))


def dot(u, v):
    return add(*(mul(x, y) for x, y in zip(u, v)))


def vadd(*vs):
    return [add(*xs) for xs in zip(*vs)]


def vsub(u, v):
    return [sub(x, y) for x, y in zip(u, v)]


def scale(s, v):
    return [mul(s, x) for x in v]


def cross(a, b):
    return [sub(mul(a[1], b[2]), mul(a[2], b[1])), sub(mul(a[2], b[0]), mul(a[0], b[2])),
            sub(mul(a[0], b[1]), mul(a[1], b[0]))]


def matvec(m, v):
    return [dot(row, v) for row in m]


def tmatvec(m, v):
    """``mᵀ v``."""
    return [dot([row[j] for row in m], v) for j in range(len(m[0]))]


def matmul(a, b):
    cols = [[row[j] for row in b] for j in range(len(b[0]))]
    return [[dot(row, c) for c in cols] for row in a]


def lin(coefs, vecs):
    """``Σ_k c_k v_k`` (``c_k`` values, ``v_k`` vectors)."""
    return vadd(*(scale(c, v) for c, v in zip(coefs, vecs))) if vecs else []


@jax.custom_jvp
def sincos(x):
    """``(sin x, cos x)``, computed once per distinct ``x`` in a compiled
    program and kept (:func:`_kept_sincos`); its derivative (the custom JVP)
    reuses them, so forward-mode AD through a model (``q̈_r``, the partials
    ``∂/∂q_i``) adds no sine of its own."""
    return _kept_sincos(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = sincos(x)
    return (s, c), (c * dx, -s * dx)


def _kept_sincos(x):
    """``(sin x, cos x)`` through a ``lax.cond`` whose predicate is always
    true but opaque to XLA (NaN included): XLA's CPU fusion otherwise
    recomputes a sine in every consumer (benchmarks/RESULTS.md), and the copies from every method of a model (each walks the
    chain) merge into one, as identical conditionals do. Under ``vmap`` of a
    caller the predicate is batched and the ``cond`` a ``select``: the same
    values. Evaluated eagerly (no trace, nothing to fuse): plain ``sin``,
    ``cos``, since a ``cond`` dispatched at every call is slow there; and off
    the CPU too, where a conditional's predicate is read back by the host at
    every evaluation."""
    if not isinstance(x, jax.core.Tracer) or jax.default_backend() != "cpu":
        return jnp.sin(x), jnp.cos(x)
    p = jnp.reshape(x, -1)[0]
    return jax.lax.cond((p == p) | jnp.isnan(p), lambda a: (jnp.sin(a), jnp.cos(a)),
                        lambda a: (a * jnp.nan, a * jnp.nan), x)


def rotation(axis, angle):
    """Rodrigues about a constant unit ``axis``: ``R_ij = c δ_ij + (1 − c) a_i a_j + s S(a)_ij``."""
    s, c = sincos(angle)
    omc = 1.0 - c
    skew = [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    out = []
    for i in range(3):
        row = []
        for j in range(3):
            aa = const(axis[i] * axis[j])
            if i == j and aa == 1.0:
                row.append(1.0)  # the axis itself: c + (1 − c) exactly
                continue
            row.append(add(c if i == j else 0.0, mul(aa, omc), mul(const(skew[i][j]), s)))
        out.append(row)
    return out


def array(values, dtype):
    """Nested lists of values as one array, the lists' axes first; the values
    (scalars for one agent, or arrays of any one trailing shape: the
    component-major layout of :mod:`mrmjax.network._minor`) and the constants are
    broadcast to their common shape."""
    flat = []

    def walk(v):
        if isinstance(v, (list, tuple)):
            for x in v:
                walk(x)
        else:
            flat.append(v)

    walk(values)
    shape = jnp.broadcast_shapes(*(jnp.shape(v) for v in flat))

    def build(v):
        if isinstance(v, (list, tuple)):
            return jnp.stack([build(x) for x in v])
        return jnp.broadcast_to(jnp.asarray(v, dtype), shape)

    return build(values)


def jvp(f, primals, tangents):
    """``jax.jvp`` of ``f`` (returning a pytree of values) that keeps its
    constant leaves constant: their tangents are ``0.0``, and their products
    stay unemitted downstream."""
    box = {}

    def live(*args):
        leaves, tree = jax.tree.flatten(f(*args))
        box["leaves"], box["tree"] = leaves, tree
        return [x for x in leaves if not is_const(x)]

    out, dout = jax.jvp(live, primals, tangents)
    leaves, tree = box["leaves"], box["tree"]
    it, dit = iter(out), iter(dout)
    prim = [x if is_const(x) else next(it) for x in leaves]
    tan = [0.0 if is_const(x) else next(dit) for x in leaves]
    return jax.tree.unflatten(tree, prim), jax.tree.unflatten(tree, tan)
