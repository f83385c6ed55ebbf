"""The network vector field of the observer (8) feeding controller (29) on
planar two-link arms, in closed form on structure-of-arrays components: a
registered implementation of that law on that robot.

:func:`mrmjax.implementation` chooses it (where :func:`applies`) instead of the generic pipeline
when the robot is :class:`~mrmjax.robots.PlanarTwoLink` and the law is
:class:`~mrmjax.laws.DistributedObserver` feeding
:class:`~mrmjax.laws.MeasuredVelocity` (:func:`c29_system`). It is the same vector field, term for term (tests compare the two
to round-off, and their gradients): every 2×2 product, the singularity-robust
inverse, its exact time derivative (what ``jax.jvp`` gives the generic path)
by the product and quotient rules, and the plant's solve by Cramer's rule.

Why it is faster (``benchmarks/RESULTS.md``, "Hot path"): every scalar
component is its own array, ``(N,)`` per team, ``(B, N)`` under a batch
``vmap`` and ``(N, B)`` in :func:`mrmjax.rollout_batch` (batch minor: XLA's
element-wise loops then run over ``B``, not over ``N`` = 4), instead of
``(N, 2, 2)`` arrays whose minor dimensions of 2 defeat vectorisation; and
:func:`fusion_barrier` marks the intermediates that XLA's CPU fusion would
otherwise recompute inside every consumer (sin and cos most of all).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mrmjax._linalg import fusion_barrier  # noqa: F401  (re-exported: the barrier the hot path relies on)
from mrmjax.network._system import Aux, Params, StateField, System
from mrmjax.laws import _c29_planar_adjoint as adjoint
from mrmjax.laws.observer import frozen_sign, switching_rates


#: The state leaves controller (29) integrates (``z, W, qd_mr`` are constant under it).
_INTEGRATED = ("q", "qd", "vhat", "xi", "ahat_d", "ahat_k")


def unpack(state) -> dict:
    """``{(leaf, i): (N,) array}``: every column of the integrated leaves of a
    :class:`~mrmjax.State`, its own contiguous array."""
    return {(k, i): getattr(state, k)[..., i] for k in _INTEGRATED for i in range(getattr(state, k).shape[-1])}


def pack(y: dict, like):
    """The :class:`~mrmjax.State` whose integrated leaves are the columns ``y``;
    the other leaves are ``like``'s."""
    cols = {}
    for (k, i), v in y.items():
        cols.setdefault(k, {})[i] = v
    return like.replace(**{k: jnp.stack([c[i] for i in range(len(c))], -1) for k, c in cols.items()})


def _layout(params, y: dict, t, batch_params: bool, order: int):
    """``(agent, cons, lead)`` for columns ``y``: ``agent(v)`` broadcasts a
    per-agent parameter column against them, ``cons(z, z0)`` is the consensus
    error ``H z − b z0`` of one component (Eqs. (9)/(10)), ``lead`` the
    leader's derivatives to ``order``, ``(order + 1, 2)`` plus the batch
    where ``t`` (shape ``(B,)``, one time per member) or the leader is batched."""
    graph = params.graph
    a = graph.adjacency
    n_batch = y["q", 0].ndim - 1
    per_member_t = jnp.ndim(t) > 0
    derivs = lambda ld, t_: ld.derivatives(t_, order)
    if batch_params:  # leaves (B, ...): per-agent ones to (N, B), per-team scalars (B,) broadcast as they are
        agent = lambda v: jnp.moveaxis(v, 0, -1)
        adj = lambda z: jnp.einsum("bij,jb->ib", a, z)
        batched_leader = bool(jax.tree.leaves(params.leader))
    else:
        agent = lambda v: v.reshape(v.shape + (1,) * n_batch)
        adj = lambda z: a @ z
        batched_leader = False
    if batched_leader:
        lead = jnp.moveaxis(jax.vmap(derivs, in_axes=(0, 0 if per_member_t else None))(params.leader, t), 0, -1)
    elif per_member_t:
        lead = jnp.moveaxis(jax.vmap(lambda t_: derivs(params.leader, t_))(t), 0, -1)
    else:
        lead = derivs(params.leader, t)
    deg, b = agent(jnp.sum(a, -1)), agent(graph.leader_access)

    def cons(z, z0, heard=None):  # heard: Σ_j a_ij z_j as received (a sampled controller), in place of A z
        return deg * z - (adj(z) if heard is None else heard) + b * (z - z0)

    return agent, cons, lead


def c29_switching(params, y: dict, dy: dict, t, batch_params: bool = False):
    """The observer's switching functions on columns: ``(σ, σ̇, σ̈)``, each a
    pair (one per task-space component) of arrays shaped like the columns
    (:func:`mrmjax._observer.switching_rates`), at ``y`` with rates ``dy``."""
    _, cons, lead = _layout(params, y, t, batch_params, 3)
    per = [switching_rates(params.gains.k1, cons, lead[:, c], y["vhat", c], dy["vhat", c], dy["xi", c]) for c in range(2)]
    return tuple(tuple(p[k] for p in per) for k in range(3))


def c29_field(params, state, t, signs=None, readings=None):
    """``(dstate/dt, aux)`` of controller (29)/(30) with observer (8)-(9), on a
    :class:`~mrmjax.State` (what :func:`mrmjax.evaluate` returns);
    ``readings``: what a sampled controller reads (:class:`~mrmjax.network._system.Readings`)."""
    frozen = None if signs is None else (signs[..., 0], signs[..., 1])
    if readings is None:
        dy, aux = c29_rates(params, unpack(state), t, signs=frozen)
    else:
        dy, aux = c29_rates(params, unpack(state), t, signs=frozen, readings=readings)
    return pack(dy, jax.tree.map(jnp.zeros_like, state)), aux


@dataclasses.dataclass(frozen=True)
class ColumnField:
    """The fixed-step :class:`~mrmjax.network._system.Field` of controller (29) on columns
    (:func:`unpack`): ``(N,)`` each, or with ``batch_minor`` ``(N, B)`` for a
    batch of ``B`` networks (every ``params`` leaf with a leading batch axis
    if ``batch_params``)."""

    params: Params
    batch_minor: bool = False
    batch_params: bool = False
    hand_vjp: bool = False

    #: RK4's stages in a loop, for one team and for a batch (benchmarks/RESULTS.md,
    #: "RK4's stages in a loop").
    unroll_rk4 = False

    def to_y(self, state):
        y = unpack(state)
        return {k: jnp.moveaxis(v, 0, -1) for k, v in y.items()} if self.batch_minor else y  # (B, N) -> (N, B)

    def to_state(self, y, like):
        return pack({k: jnp.moveaxis(v, -1, 0) for k, v in y.items()} if self.batch_minor else y, like)

    def rates(self, y, t, signs=None):
        return c29_rates(self.params, y, t, self.batch_params, signs, hand_vjp=self.hand_vjp)

    def switching(self, y, dy, t):
        return c29_switching(self.params, y, dy, t, self.batch_params)

    def per_member(self, tree):
        axis = 0 if self.batch_minor else None
        return jnp.min(jnp.stack([jnp.min(a, axis=axis) for a in jax.tree.leaves(tree)]), axis=axis and 0)

    def agent_shape(self, y):
        return y["q", 0].shape


def applies(params) -> bool:
    """Whether this implementation serves ``params``: the observer (8) feeding
    controller (29) (any ``sign_eps``) on planar two-link arms at base
    offsets (it applies no base rotation: those take the generic pipeline)."""
    from mrmjax.laws import Composite, DistributedObserver, MeasuredVelocity
    from mrmjax.robots.planar2 import PlanarTwoLink

    law = params.law
    return (isinstance(params.robot, PlanarTwoLink) and params.base_rotation is None and isinstance(law, Composite)
            and type(law.estimator) is DistributedObserver and type(law.controller) is MeasuredVelocity)


def c29_system(params, hand_vjp: bool = True):
    """The :class:`~mrmjax.network._system.System` of controller (29) on planar arms:
    :func:`c29_field` on the State (adaptive steps, the Dormand-Prince stages
    in a loop), columns for fixed steps, batch-minor columns for a batch.
    ``hand_vjp``: the batch's field takes :mod:`mrmjax.laws._c29_planar_adjoint`'s
    hand-written reverse-mode derivative (faster gradients, benchmarks/RESULTS.md;
    no forward mode: ``Params.implementation = "jax_vjp"`` for ``jax.jvp``
    through a batch). The one-team and adaptive fields keep JAX's derivative
    (the adaptive step's stiffness estimate takes ``jax.jvp`` of the field)."""
    return System(state=StateField(params, c29_field, unroll=False), fixed=ColumnField(params),
                  batched=lambda batch_params: ColumnField(params, True, batch_params, hand_vjp))


def c29_rates(params, y: dict, t, batch_params: bool = False, signs=None, readings=None, hand_vjp: bool = False):
    """``(dy/dt, aux)`` on columns ``y`` (:func:`unpack`).

    Each column is ``(N,)`` for one team, or ``(N, B)`` for a batch of ``B``
    teams with the batch minor (what :func:`mrmjax.rollout_batch` integrates:
    every element-wise loop then runs over ``B``, not over ``N`` = 4). The
    batch shares ``params``, or, with ``batch_params``, every ``params`` leaf
    has a leading batch axis. ``params.robot`` is a
    :class:`~mrmjax.robots.PlanarTwoLink`, with or without gravity.

    ``t`` is a scalar, or ``(B,)`` (one time per member, as
    :func:`mrmjax.solvers._integrate.switched_rk4_step` needs in the batch-minor
    layout). ``signs``, if given, is a pair of arrays shaped like the columns,
    the observer's ``sgn`` held per task-space component where not NaN.
    ``readings`` (one team, no batch): a sampled controller's sensed ``X, Ẋ``
    and received neighbour sums (:class:`~mrmjax.network._system.Readings`) in place
    of those computed from ``y``. ``hand_vjp``: the element-wise controller
    and plant under their hand-written reverse-mode derivative
    (:func:`mrmjax._c29_adjoint.control_and_plant_hand_vjp`; no ``jax.jvp``
    through it), else under JAX's.
    """
    g = params.gains
    gravity = params.robot.gravity
    t_bar = t if jnp.ndim(t) == 0 else t.reshape(-1)[0]
    bar = lambda *xs: fusion_barrier(t_bar, xs)
    agent, cons, lead = _layout(params, y, t, batch_params, 1)
    if readings is None:
        hcons = lambda name, c, z, z0: cons(z, z0)
    else:
        hcons = lambda name, c, z, z0: cons(z, z0, readings.heard[name][..., c])

    col = lambda m, i: agent(m[..., i])
    q1, q2, qd1, qd2 = y["q", 0], y["q", 1], y["qd", 0], y["qd", 1]
    v1, v2, xi1, xi2 = y["vhat", 0], y["vhat", 1], y["xi", 0], y["xi", 1]
    ak1, ak2 = y["ahat_k", 0], y["ahat_k", 1]
    ad = [y["ahat_d", i] for i in range(params.a_d.shape[-1])]
    l1, l2 = col(params.a_k, 0), col(params.a_k, 1)
    th = [col(params.a_d, i) for i in range(params.a_d.shape[-1])]
    bx, by = col(params.base, 0), col(params.base, 1)

    x0, y0, xd0, yd0 = lead[0, 0], lead[0, 1], lead[1, 0], lead[1, 1]
    if readings is not None and readings.leader is not None:  # per agent, (N,) columns
        (x0, y0), (xd0, yd0) = (jnp.moveaxis(a, -1, 0) for a in readings.leader)

    # Observer (8)-(9).
    vb1, vb2 = hcons("vhat", 0, v1, xd0), hcons("vhat", 1, v2, yd0)
    dv1, dv2 = -(g.k1 + 1.0) * v1 - xi1, -(g.k1 + 1.0) * v2 - xi2
    fr1, fr2 = (None, None) if signs is None else signs
    dxi1 = g.k2 * vb1 + g.k3 * frozen_sign(vb1, params.sign_eps, fr1)
    dxi2 = g.k2 * vb2 + g.k3 * frozen_sign(vb2, params.sign_eps, fr2)

    # Measurement with the true kinematics (4)-(5).
    s1, c1, s2, c2 = jnp.sin(q1), jnp.cos(q1), jnp.sin(q2), jnp.cos(q2)
    s12, c12 = jnp.sin(q1 + q2), jnp.cos(q1 + q2)
    s1, c1, s2, c2, s12, c12 = bar(s1, c1, s2, c2, s12, c12)
    w12 = qd1 + qd2
    px = l1 * c1 + l2 * c12 + bx
    py = l1 * s1 + l2 * s12 + by
    xdot = -l1 * s1 * qd1 - l2 * s12 * w12
    ydot = l1 * c1 * qd1 + l2 * c12 * w12
    if readings is not None:
        px, py, xdot, ydot = readings.x[..., 0], readings.x[..., 1], readings.xdot[..., 0], readings.xdot[..., 1]
    e1, e2 = hcons("X", 0, px, x0), hcons("X", 1, py, y0)
    de1, de2 = hcons("Xd", 0, xdot, xd0), hcons("Xd", 1, ydot, yd0)
    e1, e2, de1, de2, xdot, ydot = bar(e1, e2, de1, de2, xdot, ydot)

    # Controller (29)/(30) and the plant (1), element-wise (:mod:`mrmjax._c29_adjoint`).
    lim = params.tau_max
    x = dict(s1=s1, c1=c1, s2=s2, c2=c2, s12=s12, c12=c12, qd1=qd1, qd2=qd2, v1=v1, v2=v2, dv1=dv1, dv2=dv2,
             ak1=ak1, ak2=ak2, e1=e1, e2=e2, de1=de1, de2=de2, xdot=xdot, ydot=ydot, k4=g.k4, alpha=g.alpha,
             gamma1=g.gamma1, gamma2=g.gamma2, w0=params.w0, mu0=params.mu0)
    law = adjoint.control_and_plant_hand_vjp if hand_vjp else adjoint.control_and_plant
    n_d = 5 if gravity else 3
    o, dad = law(x, tuple(ad[:n_d]), tuple(th[:n_d]), None if lim is None else (col(lim, 0), col(lim, 1)), t_bar)
    qdd1, qdd2, dak1, dak2, tau1, tau2, w2 = (o[k] for k in ("qdd1", "qdd2", "dak1", "dak2", "tau1", "tau2", "w2"))

    dy = {("q", 0): qd1, ("q", 1): qd2, ("qd", 0): qdd1, ("qd", 1): qdd2, ("vhat", 0): dv1, ("vhat", 1): dv2,
          ("xi", 0): dxi1, ("xi", 1): dxi2, ("ahat_k", 0): dak1, ("ahat_k", 1): dak2}
    dy.update({("ahat_d", i): jnp.broadcast_to(d, q1.shape) for i, d in enumerate(dad)})
    w = jnp.sqrt(jax.lax.stop_gradient(jnp.maximum(w2, 0.0)))
    return dy, Aux(jnp.stack([tau1, tau2], -1), w)


#: What :func:`mrmjax.implementation` calls: ``system(params, hand_vjp)``.
system = c29_system
