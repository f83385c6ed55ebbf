"""The network: parameters, state, and the vector field as a pipeline of pure
stages (measurement → observer → controller → adaptation → plant).

Like diffrax's ``ODETerm``, a :class:`Field` is all a rollout knows of what it
integrates: how a :class:`State` is laid out for integration (``to_y`` /
``to_state``), the rates ``rates(y, t, signs) -> (dy, aux)``, the observer's
switching functions that the located integrators end their steps at, and the
per-agent shape of what ``aux`` reports. A :class:`System` holds a network's
fields in the forms the integrators take; :func:`mrmjax._field.system_for`
chooses it.

Parameters hold what a rollout does not change (true robots, gains, graph,
leader, damping); state holds what it integrates. Both are pytrees with the
agent axis first; only the robot model, the controller's name and the sign
smoothing are static.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp

from mrmjax._controller import (filtered_velocity_law, forward_dynamics, measured_velocity_law, reference_velocity,
                                saturate)
from mrmjax._graph import consensus_error
from mrmjax._linalg import manipulability, matvec
from mrmjax._minor import Layout, from_minor, to_minor
from mrmjax._observer import observer, switching_gain as _switching_gain, switching_rates
from mrmjax.robots.team import per_agent

CONTROLLERS = ("observer", "c29", "c43")
GAIN_NAMES = ("k1", "k2", "k3", "k4", "k5", "k6", "alpha", "gamma1", "gamma2", "gamma3", "gamma4", "lambda1")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Gains:
    """Every gain of the paper, as scalar array leaves (so ``grad`` reaches them).

    Observer (8): ``k1, k2, k3``. Controller (29)/(30): ``k4, alpha, gamma1,
    gamma2``. Controller (43)/(44): ``k5, k6, alpha, gamma1, gamma3, gamma4,
    lambda1``.
    """

    k1: jax.Array
    k2: jax.Array
    k3: jax.Array
    k4: jax.Array
    k5: jax.Array
    k6: jax.Array
    alpha: jax.Array
    gamma1: jax.Array
    gamma2: jax.Array
    gamma3: jax.Array
    gamma4: jax.Array
    lambda1: jax.Array

    def replace(self, **kw) -> "Gains":
        """New gains; values take the dtype of the ones they replace (a Python
        float would otherwise be weakly typed and recompile a jitted rollout)."""
        kw = {k: jnp.asarray(v, dtype=jnp.result_type(getattr(self, k))) for k, v in kw.items()}
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Everything fixed during a rollout.

    Attributes:
      graph: a :class:`~mrmjax.Graph`, or a :class:`~mrmjax.SwitchingGraph` (the
        rollout and :func:`evaluate` take the graph in force at the time).
      gains: :class:`Gains`.
      leader: a leader pytree (:class:`mrmjax.Circle`, :class:`mrmjax.LeaderFunction`).
      a_k, a_d: TRUE kinematic (N, n_k) and dynamic (N, n_d) parameters; the
        controllers never read them.
      base: (N, n_x) known base offsets of the arms.
      w0, mu0: singularity-robust inverse (spec section 6).
      robot: the robot model, or a :class:`~mrmjax.robots.MixedTeam` (static).
      controller: ``"observer"`` (plant frozen), ``"c29"`` or ``"c43"`` (static).
      sign_eps: 0 for the exact ``sgn``; > 0 for ``tanh(x/eps)`` (static).
      tau_max: (N, n_q) torque limits: the plant receives
        ``clip(τ, −τ_max, τ_max)`` while the laws keep their commanded ``τ``
        (spec section 10); None (default): no limits.
      sampling: a :class:`~mrmjax._sampled.Sampling` (``[implementation]
        control_period``): the laws run as a digital controller at a period,
        on sensed values and received messages (spec section 10); None
        (default): the continuous model.
    """

    graph: Any
    gains: Gains
    leader: Any
    a_k: jax.Array
    a_d: jax.Array
    base: jax.Array
    w0: jax.Array
    mu0: jax.Array
    robot: Any = dataclasses.field(metadata=dict(static=True))
    controller: str = dataclasses.field(default="c29", metadata=dict(static=True))
    sign_eps: float = dataclasses.field(default=0.0, metadata=dict(static=True))
    tau_max: Any = None
    sampling: Any = None

    @property
    def n_agents(self) -> int:
        return self.a_k.shape[-2]

    def replace(self, **kw) -> "Params":
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class State:
    """Everything a rollout integrates, agent axis first.

    ``q, qd`` (N, n_q) joints; ``vhat, xi`` (N, n_x) observer (8);
    ``ahat_d`` (N, n_d), ``ahat_k`` (N, n_k) estimates; ``z`` (N, n_x) and
    ``W`` (N, n_x, n_k) filters (40)-(41) and ``qd_mr`` (N, n_q) modified
    reference (42), used by controller (43) only (constant otherwise).
    """

    q: jax.Array
    qd: jax.Array
    vhat: jax.Array
    xi: jax.Array
    ahat_d: jax.Array
    ahat_k: jax.Array
    z: jax.Array
    W: jax.Array
    qd_mr: jax.Array

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Aux:
    """What the vector field computes on the way that a rollout reports:
    the commanded torque ``tau`` (N, n_q; the plant receives it clipped to
    ``Params.tau_max``) and ``w = |det Ĵ|`` (N,)."""

    tau: jax.Array
    w: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Readings:
    """What a sampled controller reads at a sample in place of what the field
    would compute from the state itself (spec section 10): the sensed
    task-space position ``x`` and velocity ``xdot`` (N, n_x), and ``heard``,
    per message name (:func:`messages`), ``Σ_j A_ij m_ij`` (N, n_x) over the
    copies ``m_ij`` of agent ``j``'s message that agent ``i`` last received;
    ``leader``: None (the leader's ``X0, Ẋ0`` at the field's time), or
    ``(X0, Ẋ0)`` as each agent has them, each (N, n_x) (a delayed leader)."""

    x: jax.Array
    xdot: jax.Array
    heard: dict
    leader: Any = None


def messages(params: Params, state: State, x: jax.Array, xdot: jax.Array) -> dict:
    """What each agent broadcasts at a sample (spec section 10), each (N, n_x):
    the values its neighbours' laws use in their sums over ``j``. ``vhat``
    (observer (9)); with a plant ``X``; for (29) ``Xd`` (``Ẋ_j``, in ``ė``);
    for (43) ``Xhatd`` (``X̂̇_j = Ĵ_j q̇_j``). ``state`` holds the sensed
    ``q, q̇``; ``x, xdot`` are the sensed ``X, Ẋ``."""
    out = {"vhat": state.vhat}
    if params.controller == "observer":
        return out
    out["X"] = x
    if params.controller == "c29":
        out["Xd"] = xdot
    elif params.controller == "c43":
        jhat = per_agent(params.robot, lambda r, q, ak: r.jacobian(q, ak), state.q, state.ahat_k)
        out["Xhatd"] = jnp.einsum("nij,nj->ni", jhat, state.qd)
    return out


def records(params: Params, state: State, t: jax.Array, tau: jax.Array) -> dict:
    """The ``.npz`` fields of a record with the commanded torque ``tau``:
    leader ``X0, Xd0``; per agent ``X, q, qd, tau``, ``vhat, ahat_d,
    ahat_k``, and with torque limits ``tau_applied`` (what the plant receives)."""
    lead = params.leader.derivatives(t, 1)
    x, _ = measure(params, state)
    out = dict(X0=lead[0], Xd0=lead[1], X=x, q=state.q, qd=state.qd, tau=tau,
               vhat=state.vhat, ahat_d=state.ahat_d, ahat_k=state.ahat_k)
    if params.tau_max is not None:
        out["tau_applied"] = saturate(tau, params.tau_max)
    return out


def measure(params: Params, state: State) -> tuple[jax.Array, jax.Array]:
    """Task-space position and velocity with the TRUE kinematics, Eqs. (4)-(5)."""
    x = per_agent(params.robot, lambda r, q, ak: r.forward_kinematics(q, ak), state.q, params.a_k) + params.base
    j = per_agent(params.robot, lambda r, q, ak: r.jacobian(q, ak), state.q, params.a_k)
    return x, jnp.einsum("nij,nj->ni", j, state.qd)


def switching(params: Params, state: State, deriv: State, t: jax.Array):
    """``(σ, σ̇, σ̈)``, each (N, n_x): the observer's switching functions
    ``v̄`` (9) at ``state`` and their one-sided derivatives along ``deriv``
    (:func:`mrmjax._observer.switching_rates`)."""
    lead = params.leader.derivatives(t, 3)
    cons = lambda z, z0: consensus_error(params.graph, z, z0)
    return switching_rates(params.gains.k1, cons, lead, state.vhat, deriv.vhat, deriv.xi)


def observer_switching(params: Params, state: State, t: jax.Array, signs=None):
    """:func:`switching` with the observer's rates (8) computed here, with
    ``signs`` held (NaN: evaluated): the observer alone, not the whole field."""
    g = params.gains
    vbar = consensus_error(params.graph, state.vhat, params.leader.derivatives(t, 1)[1])
    dvhat, dxi = observer(state.vhat, state.xi, vbar, g.k1, g.k2, g.k3, params.sign_eps, signs)
    return switching(params, state, state.replace(vhat=dvhat, xi=dxi), t)


def switching_gain(params: Params, state: State) -> jax.Array:
    """``∂σ̈/∂sgn`` of :func:`switching`'s ``σ̈``, ``(N n_x, N n_x)``, row-major
    over ``(N, n_x)`` (:func:`mrmjax._observer.switching_gain`)."""
    cons = lambda z, z0: consensus_error(params.graph, z, z0)
    return _switching_gain(params.gains.k3, cons, state.vhat.shape)


def evaluate_generic(params: Params, state: State, t: jax.Array, signs=None,
                     readings: Readings | None = None) -> tuple[State, Aux]:
    """:func:`mrmjax.evaluate` through the robot interface, for any robot and
    controller, on a :class:`State` (agent axis first): :func:`rates_minor`
    on the state laid out component-major (:mod:`mrmjax._minor`).

    ``readings`` (a sampled controller, spec section 10): the measurement
    and the neighbours' terms of every sum over ``j`` are taken from it
    (:class:`Readings`) instead of from ``state``."""
    s = None if signs is None else to_minor(signs, False)
    dy, aux = rates_minor(params, to_minor(state, False), t, s, readings, Layout())
    return from_minor(dy, False), aux


def rates_minor(params: Params, y: State, t: jax.Array, signs=None, readings: Readings | None = None,
                lay: Layout = Layout()) -> tuple[State, Aux]:
    """The generic pipeline on a component-major state ``y`` (``q`` ``(n_q,
    N)``, or ``(n_q, N, B)`` for a batch: :class:`~mrmjax._minor.Layout`):
    measurement, observer, the laws of every agent at once, plant. ``signs``
    is laid out like ``y.vhat``; ``readings`` (one team) agent-first, as
    :class:`Readings` says. ``aux``: ``tau`` agent-first (``(N[, B], n_q)``)
    and ``w`` ``(N[, B])``."""
    robot, g, graph = params.robot, params.gains, params.graph
    lead = lay.leader(params.leader, t, 1)
    x0, xd0 = lead[0], lead[1]
    if readings is not None and readings.leader is not None:
        x0, xd0 = (to_minor(a, False) for a in readings.leader)
    if readings is None:
        cons = lambda name, z, z0: lay.consensus(graph, z, z0)
    else:
        cons = lambda name, z, z0: lay.consensus(graph, z, z0, to_minor(readings.heard[name], False))
    per = lambda fn, *a: lay.per_agent(robot, fn, *a)
    a_k, a_d, base = lay.agent(params.a_k), lay.agent(params.a_d), lay.agent(params.base)
    w0, mu0 = params.w0, params.mu0

    # Observer (8)-(9).
    vbar = cons("vhat", y.vhat, xd0)
    dvhat, dxi = observer(y.vhat, y.xi, vbar, g.k1, g.k2, g.k3, params.sign_eps, signs)

    zeros = jax.tree.map(jnp.zeros_like, y)
    agent_first = lambda a: jnp.moveaxis(a, 0, -1)
    if params.controller == "observer":
        w = per(lambda r, q, ak: manipulability(r.jacobian(q, ak)), y.q, y.ahat_k)
        return zeros.replace(vhat=dvhat, xi=dxi), Aux(agent_first(jnp.zeros_like(y.q)), w)

    if readings is None:  # Eqs. (4)-(5) with the true kinematics
        x = per(lambda r, q, ak: r.forward_kinematics(q, ak), y.q, a_k) + base
        xdot = matvec(per(lambda r, q, ak: r.jacobian(q, ak), y.q, a_k), y.qd)
    else:
        x, xdot = to_minor(readings.x, False), to_minor(readings.xdot, False)
    e = cons("X", x, x0)
    if params.controller == "c29":
        de = cons("Xd", xdot, xd0)
        law = lambda r, *a: measured_velocity_law(r, g, w0, mu0, *a)
        tau, dak, dad, w = per(law, y.q, y.qd, y.vhat, dvhat, y.ahat_k, y.ahat_d, e, de, xdot)
        extra = {}
    elif params.controller == "c43":
        jhat = per(lambda r, q, ak: r.jacobian(q, ak), y.q, y.ahat_k)
        e_hat_dot = cons("Xhatd", matvec(jhat, y.qd), xd0)
        law = lambda r, *a: filtered_velocity_law(r, g, w0, mu0, *a)
        tau, dak, dad, dz, dw, qdd_mr, w = per(law, y.q, y.qd, x, y.vhat, dvhat, y.ahat_k, y.ahat_d, y.z, y.W,
                                               y.qd_mr, e, e_hat_dot)
        extra = dict(z=dz, W=dw, qd_mr=qdd_mr)
    else:
        raise ValueError(f"controller {params.controller!r} is unknown; choose one of {CONTROLLERS}")

    qdd = per(forward_dynamics, y.q, y.qd, saturate(tau, lay.agent(params.tau_max)), a_d)
    deriv = zeros.replace(q=y.qd, qd=qdd, vhat=dvhat, xi=dxi, ahat_d=jnp.broadcast_to(dad, y.ahat_d.shape),
                          ahat_k=jnp.broadcast_to(dak, y.ahat_k.shape), **extra)
    return deriv, Aux(agent_first(tau), w)


class Field(Protocol):
    """The vector field of one network (or a batch of them) in one layout ``y``."""

    def to_y(self, state: State) -> Any:
        """The integrated representation of ``state``."""

    def to_state(self, y: Any, like: State) -> State:
        """The :class:`~mrmjax.State` of ``y``; leaves ``y`` does not integrate are ``like``'s."""

    def rates(self, y: Any, t: jax.Array, signs=None) -> tuple[Any, Aux]:
        """``(dy/dt, aux)``; ``signs`` (shaped like the switching functions)
        holds the observer's ``sgn`` where it is not NaN. (A
        :class:`StateField` also takes ``readings``, what a sampled
        controller reads: :class:`Readings`.)"""

    def switching(self, y: Any, dy: Any, t: jax.Array):
        """``(σ, σ̇, σ̈)``: the observer's switching functions at ``y`` and
        their one-sided derivatives along the rates ``dy``."""

    def observer_switching(self, y: Any, t: jax.Array, signs=None):
        """:meth:`switching` with the observer's own rates (``signs`` held):
        the observer alone, not the whole field."""

    def switching_gain(self, y: Any) -> jax.Array:
        """``∂σ̈/∂sgn``, ``(n, n)`` over the flattened switching functions."""

    def per_member(self, tree) -> jax.Array:
        """The minimum of a tree shaped like the switching functions per
        trajectory: a scalar, or ``(B,)`` for a batch."""

    def agent_shape(self, y: Any) -> tuple:
        """The shape of ``aux.w``: ``(N,)``, or ``(N, B)`` batch minor."""

    def error_part(self, y: Any) -> Any:
        """The part of ``y`` that an adaptive error test controls (all but the
        observer's ``v̂, ξ``, spec section 7)."""

    #: Whether an adaptive step traces its stages apart (else in a loop).
    unroll: bool
    #: Whether a fixed (RK4) step traces its stages apart (else in a loop).
    unroll_rk4: bool


@dataclasses.dataclass(frozen=True)
class StateField:
    """A :class:`Field` on the :class:`~mrmjax.State` itself.

    ``evaluate(params, state, t, signs) -> (dstate, aux)`` is the vector field
    (default: the generic pipeline :func:`mrmjax._system.evaluate_generic`); the
    switching functions are the observer's (robot-independent). ``unroll``:
    whether an adaptive step traces its stages apart (False: in a loop, one
    copy of an expensive field in the compiled program); ``unroll_rk4``: the
    same for a fixed step (one team's: in a loop, faster to compile,
    :func:`mrmjax._integrate._rk4_from`)."""

    params: Params
    evaluate: Callable = evaluate_generic
    unroll: bool = True
    unroll_rk4 = False  # not a field: one team's fixed steps always loop

    def to_y(self, state):
        return state

    def to_state(self, y, like):
        return y

    def rates(self, y, t, signs=None, readings=None):
        if readings is None:
            return self.evaluate(self.params, y, t, signs)
        return self.evaluate(self.params, y, t, signs, readings)

    def switching(self, y, dy, t):
        return switching(self.params, y, dy, t)

    def observer_switching(self, y, t, signs=None):
        return observer_switching(self.params, y, t, signs)

    def switching_gain(self, y):
        return switching_gain(self.params, y)

    def per_member(self, tree):
        return jnp.min(jnp.stack([jnp.min(a) for a in jax.tree.leaves(tree)]))

    def agent_shape(self, y):
        return y.q.shape[:-1]

    def error_part(self, y):
        return y.replace(vhat=None, xi=None)


@dataclasses.dataclass(frozen=True)
class MinorField:
    """The generic pipeline's fixed-step :class:`Field`, component-major
    (:func:`rates_minor`, :mod:`mrmjax._minor`): one team's leaves
    ``(*c, N)``, or with ``batch`` a batch of ``B`` teams' ``(*c, N, B)``
    (every ``params`` leaf with a leading batch axis if ``batch_params``).
    ``z, W, q̇_mr`` are integrated under controller (43) only (None in ``y``
    otherwise: constant, as the closed form's columns leave them)."""

    params: Params
    batch: bool = False
    batch_params: bool = False

    @property
    def layout(self) -> Layout:
        return Layout(self.batch, self.batch_params)

    @property
    def unroll_rk4(self) -> bool:
        # A batch's RK4 stages apart: they fuse across the batch (its forward
        # run 8 % faster at 1,024 than in a loop); one team's in a loop
        # (faster to compile, as fast or faster to run: benchmarks/RESULTS.md).
        return self.batch

    def to_y(self, state):
        y = to_minor(state, self.batch)
        # What only controller (43) moves (its filters and modified reference) is not integrated otherwise.
        return y if self.params.controller == "c43" else y.replace(z=None, W=None, qd_mr=None)

    def to_state(self, y, like):
        s = from_minor(y, self.batch)
        return s.replace(**{k: getattr(like, k) for k in ("z", "W", "qd_mr") if getattr(s, k) is None})

    def rates(self, y, t, signs=None):
        return rates_minor(self.params, y, t, signs, None, self.layout)

    def switching(self, y, dy, t):
        lay, p = self.layout, self.params
        lead = lay.leader(p.leader, t, 3)
        cons = lambda z, z0: lay.consensus(p.graph, z, z0)
        return switching_rates(p.gains.k1, cons, lead, y.vhat, dy.vhat, dy.xi)

    def per_member(self, tree):
        if not self.batch:
            return jnp.min(jnp.stack([jnp.min(a) for a in jax.tree.leaves(tree)]))
        per = lambda a: jnp.min(a.reshape(-1, a.shape[-1]), axis=0)
        return jnp.min(jnp.stack([per(a) for a in jax.tree.leaves(tree)]), axis=0)

    def agent_shape(self, y):
        return y.q.shape[1:]


@dataclasses.dataclass(frozen=True)
class System:
    """One network's field in the forms the integrators take.

    Attributes:
      state: the :class:`Field` on the :class:`~mrmjax.State` (the adaptive
        integrator's, whose power iteration and error norm are defined on the
        State's leaves; :func:`evaluate`; what a sample records).
      fixed: the :class:`Field` fixed-step integration runs on (its fastest
        layout; ``state`` where there is no other). A fixed-step field needs
        ``to_y, to_state, rates, switching, per_member, agent_shape, unroll_rk4`` only.
      batched: ``batched(batch_params) -> Field`` on a batch of networks with
        the batch as the MINOR axis of every array, or None: a batch is then
        ``vmap`` of one rollout.
    """

    state: Field
    fixed: Field
    batched: Callable[[bool], Field] | None = None


def initial_state(params: Params, q, qd, vhat, ahat_k, ahat_d, t0: float = 0.0) -> State:
    """The paper's initial state: ``ξ(0) = 0``, ``z(0) = X(0)``, ``W(0) = 0`` and
    ``q̇_mr(0) = Ĵ⁻¹ (v̂ − k5 Σ_j a_ij (X_i − X_j))`` (spec section 5)."""
    dtype = jnp.asarray(params.a_k).dtype
    q, qd, vhat, ahat_k, ahat_d = (jnp.asarray(a, dtype) for a in (q, qd, vhat, ahat_k, ahat_d))
    n, robot = q.shape[0], params.robot
    s = State(q=q, qd=qd, vhat=vhat, xi=jnp.zeros_like(vhat), ahat_d=ahat_d, ahat_k=ahat_k,
              z=jnp.zeros_like(vhat), W=jnp.zeros((n, robot.n_x, robot.n_k), dtype), qd_mr=jnp.zeros_like(q))
    # Without the implementation settings, which it does not read: one compilation for every implementation.
    return _filters_at_start(params.replace(sampling=None, tau_max=None), s, jnp.asarray(t0, dtype))


@jax.jit
def _filters_at_start(params: Params, s: State, t0: jax.Array) -> State:
    """``z(0) = X(0)`` and ``q̇_mr(0)`` of :func:`initial_state`; jitted, since
    eager evaluation compiles every primitive of a general robot model apart
    (10 s for a serial arm's first scenario)."""
    robot = params.robot
    x, _ = measure(params, s)
    x0 = params.leader.derivatives(t0, 0)[0]
    e = consensus_error(params.graph.active(t0), x, x0)
    qd_mr = per_agent(robot, lambda r, q_, ak, v, e_: reference_velocity(r, q_, ak, v, e_, params.gains.k5, params.w0,
                                                                          params.mu0)[0], s.q, s.ahat_k, s.vhat, e)
    return s.replace(z=x, qd_mr=qd_mr)
