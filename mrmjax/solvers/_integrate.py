"""Integrators: fixed-step RK4 with a step schedule, and Dormand–Prince 5(4)
whose step follows the vector field's own spectral radius and an error test
that leaves the observer out (spec section 7), and ends at the observer's
sign switches.

Both advance ``y`` over one save interval at a time and share :func:`rk4_step`.
The vector field is ``f(y, t) -> (dy/dt, aux)`` with ``aux.w`` the per-agent
``|det Ĵ|`` that health reports; :func:`switched_rk4_step` (``RK4(locate_switches=True)``)
calls ``f(y, t, signs)`` with the observer's signs held.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax
import jax.numpy as jnp

from mrmjax._linalg import fusion_barrier  # noqa: F401 (the barrier the steps take; re-exported)

#: |h λ| kept below this: classical RK4 is stable on the negative real axis to
#: 2.785 and on the imaginary axis to 2.828; Dormand–Prince 5(4) on the real
#: axis to 3.307. 2.5 leaves a margin for both.
STABILITY_LIMIT = 2.5


@dataclasses.dataclass(frozen=True)
class RK4:
    """Classical RK4 at fixed steps; differentiable in reverse mode.

    Attributes:
      dt: step after the schedule's last segment.
      schedule: ``((t_end, dt), ...)``: step ``dt`` until ``t_end``, in order.
        Segment ends snap to the save grid; each step is shrunk (never grown)
        to divide the save interval.
      checkpoint: rematerialise in the backward pass. Without
        ``memory_budget``, in three levels (blocks of ⌊√n⌋ save intervals,
        each interval, each step), so a gradient stores O(√n_samples +
        n_substeps) states and no stage intermediates.
      memory_budget: MiB (a positive number) that the backward pass may
        use, with ``checkpoint``: the levels and block lengths are then
        chosen per segment of the schedule (:mod:`mrmjax.solvers._checkpoint`) as
        the fewest recomputations whose estimated peak fits (from the state
        size, the batch and the number of steps); None: the three levels.
        The budget is the whole ``rollout_batch`` call's (a ``vmap`` of
        ``rollout`` of your own: each member's). The gradient is the same
        to round-off under any schedule; ``mrmjax.solvers._rollout.checkpoint_schedule``
        says which was chosen.
      locate_switches: split each step at the first zero of the observer's
        switching functions ``v̄`` inside it (:func:`switched_rk4_step`), so
        no RK4 stage straddles that jump of ``sgn``. Where switches are
        isolated (Simulation 2 from 1 s to 3 s) this restores RK4's accuracy:
        1e-4 m at a 2.5 ms step where plain RK4 needs 0.4 ms
        (``benchmarks/quick.json``); where they cluster it helps less, and
        with the observer sliding at 2.5 ms it is worse than plain RK4
        (docs/integration.md, ``experiments/located_rk4.py``).
        A step with a switch in the batch costs two RK4 sub-steps (eight
        field evaluations, not four). Ignored with the smooth sign
        (``sign_eps > 0``; scenario and sweep files reject the pair) and by
        the adaptive integrator.
    """

    dt: float = 1e-3
    schedule: tuple = ()
    checkpoint: bool = False
    locate_switches: bool = False
    memory_budget: float | None = None

    def __post_init__(self):
        check_memory_budget(self.memory_budget, "RK4.memory_budget")

    def refined(self, factor: float) -> "RK4":
        """The same schedule with every step ``factor`` times smaller."""
        return dataclasses.replace(self, dt=self.dt / factor,
                                   schedule=tuple((t, h / factor) for t, h in self.schedule))


def check_memory_budget(value, name: str = "memory_budget") -> None:
    """Raise ``ValueError`` unless ``value`` is None or a finite number of MiB > 0."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} = {value!r} must be a finite number of MiB > 0 (e.g. 256), "
                         "or None for the least-memory checkpointing")


@dataclasses.dataclass(frozen=True)
class Adaptive:
    """Dormand–Prince 5(4) whose step answers to two limits (spec section 7):

    * stability: ``h ≤ safety · STABILITY_LIMIT / ρ`` (2.5), ``ρ`` the spectral radius of
      ``∂f/∂y`` from ``n_power`` warm-started power iterations with ``jvp`` at
      each accepted state (``sgn`` has zero derivative, so the observer's
      discontinuity does not disturb it);
    * accuracy: the embedded error estimate of every component EXCEPT the
      observer's ``v̂, ξ`` must be ≤ ``atol + rtol |y|`` (max norm). The observer's
      ``sgn`` would otherwise collapse the step once it slides; its accuracy is
      set by ``h_max`` instead;
    * switches (``locate_switches``, the default with the exact sign): every
      step is a :func:`located_dp5_step`: it ends at the observer's first
      sign switch, holds every sign over the step, and holds the Filippov
      value of the sign for components that slide (switches that come back
      within ``h_switch_min``). Before 3 s and after 10 s of the paper's
      scenarios this puts the default within 2e-6 (``v̂``, Simulation 1) and
      1e-5 m (``X``) of converged fixed-step references (docs/integration.md,
      ``experiments/convergence.py``); sampling the sign at the stages at
      ``h_max = 5e-4`` (``locate_switches=False``, the previous default) left
      1.7e-3 and 1.4e-4.

    A step is rejected and retried when the error test fails, the new state's
    ``ρ h`` leaves the stability region, or a value is non-finite. A step cut
    short by a switch (like one snapped to a save time) does not shrink the
    next. Forward mode only (``while_loop``): use :class:`RK4` for
    reverse-mode gradients. ``Health.min_step`` counts only steps that the
    error and stability tests chose (not those ended by a switch).

    Attributes:
      rtol, atol: error tolerances of the non-observer components (raised to
        50 machine epsilons where the dtype cannot resolve them: float32).
      safety: fraction of the stability limit used.
      h_max: largest step (sets the observer's accuracy between switches;
        with ``locate_switches=False`` use 5e-4, the previous default).
      h_min: a step below this stalls the trajectory (reported, state NaN).
      n_power, n_power_init: power iterations per step / at the start.
      max_steps: steps per save interval before the trajectory is stalled.
      locate_switches: end steps at the observer's sign switches and hold
        the sliding sign (ignored with the smooth sign, ``sign_eps > 0``).
      h_switch_min: a switched component whose return is closer than this
        slides (its Filippov sign is held); also the shortest step a switch
        may end (at least 16 machine epsilons of the horizon: float32).
    """

    rtol: float = 1e-7
    atol: float = 1e-7
    safety: float = 0.5
    h_max: float = 1e-3
    h_min: float = 1e-11
    n_power: int = 2
    n_power_init: int = 20
    max_steps: int = 1_000_000
    locate_switches: bool = True
    h_switch_min: float = 1e-4

    def refined(self, factor: float) -> "Adaptive":
        """A ``factor`` times tighter run: tolerances, safety and ``h_max`` divided by it."""
        return dataclasses.replace(self, rtol=self.rtol / factor, atol=self.atol / factor,
                                   safety=self.safety / factor, h_max=self.h_max / factor)


# Dormand–Prince 5(4) tableau.
_DP_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_DP_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_DP_B = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0)
_DP_E = tuple(b - b4 for b, b4 in zip(_DP_B, (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200,
                                               187 / 2100, 1 / 40)))


def dp5_step(f, y, t, h, unroll: bool = True):
    """One Dormand–Prince step: ``(y5, y5 − y4, aux at (y, t))``."""
    k1, aux = f(y, t)
    y1, e = _dp5_from(f, y, t, h, k1, unroll)
    return y1, e, aux


def _dp5_from(f, y, t, h, k1, unroll: bool = True):
    """Dormand–Prince over ``h`` from ``y`` at ``t`` whose first stage ``k1`` is
    known: ``(y5, y5 − y4)``. ``unroll=False`` evaluates the six further
    stages in a loop, so the compiled program holds ``f`` once, not six
    times (the same step to round-off: compile time for an expensive ``f``)."""
    if not unroll:
        return _dp5_looped(f, y, t, h, k1)
    ks = [k1]
    for c, row in zip(_DP_C[1:], _DP_A[1:]):
        yi = y
        for a, k in zip(row, ks):
            if a != 0.0:
                yi = _axpy(h * a, k, yi)
        ks.append(f(yi, t + c * h)[0])
    comb = lambda w: jax.tree.map(lambda *kk: sum(wi * ki for wi, ki in zip(w, kk) if wi != 0.0), *ks)
    return _axpy(h, comb(_DP_B), y), jax.tree.map(lambda e: h * e, comb(_DP_E))


def _dp5_looped(f, y, t, h, k1):
    """:func:`_dp5_from` with the stages as a ``fori_loop`` over a stacked (7, ...) buffer."""
    a = jnp.asarray([row + (0.0,) * (6 - len(row)) for row in _DP_A[1:]], jnp.result_type(h))  # (6, 6)
    c = jnp.asarray(_DP_C[1:], jnp.result_type(h))
    ks = jax.tree.map(lambda k: jnp.zeros((7,) + k.shape, k.dtype).at[0].set(k), k1)

    def stage(i, ks):
        yi = jax.tree.map(lambda yy, kk: yy + h * jnp.tensordot(a[i], kk[:6], axes=1), y, ks)
        ki = f(yi, t + c[i] * h)[0]
        return jax.tree.map(lambda kk, k: kk.at[i + 1].set(k), ks, ki)

    ks = jax.lax.fori_loop(0, 6, stage, ks)
    comb = lambda w: jax.tree.map(lambda kk: jnp.tensordot(jnp.asarray(w, kk.dtype), kk, axes=1), ks)
    return _axpy(h, comb(_DP_B), y), jax.tree.map(lambda e: h * e, comb(_DP_E))


def located_dp5_step(f, switching, sign_gain, y, t, h, mode, h_switch_min, h_floor=0.0, unroll: bool = True):
    """One Dormand–Prince step that ends at the observer's first sign switch
    inside it and holds every sign over the step, or its Filippov value where
    the observer slides (the adaptive counterpart of :func:`switched_rk4_step`).

    Each switching function ``v̄`` is predicted over ``[0, h]`` from its value
    and one-sided first two derivatives at the start (``switching(y, t,
    signs) -> (σ, σ̇, σ̈)``, exact for the signs held; the observer alone, so
    it costs far less than ``f``); the step is shortened to the
    earliest zero, so the field is smooth over it and DP5 keeps its order,
    and the components that cross at its end are *pending*: the next step
    holds their new sign from its start (even where ``σ`` there is a
    round-off away from zero on the old side). Each switch ends its own step,
    so no step holds two.

    A pending component that would come straight back (its return closer than
    ``h_switch_min``) has reached the end of a chain of ever faster switches:
    it *slides* (``σ = σ̇ = 0``). From then on it holds, instead of ±1, the
    value ``u`` of its sign that keeps ``σ̈`` at ``−ω² σ − 2ω σ̇`` (``ω =
    0.5/max(h, h_switch_min)``: ≈ 0, the Filippov sliding value, with a correction that keeps the
    discrete ``σ`` on its surface), solved jointly for all sliding components
    from ``sign_gain = ∂σ̈/∂u`` (``(n, n)`` over the flattened ``σ``; ``σ̈``
    is affine in the signs). A component whose ``|u|`` would exceed 1 cannot
    slide: it holds ``sgn u`` and leaves. A zero closer than ``h_floor`` (the
    resolution of ``t``) is not located but sampled at the stages.

    ``f(y, t, signs)`` holds the sign at the values of ``signs`` (shaped like
    ``σ``) that are not NaN; ``unroll`` as in :func:`_dp5_from`. ``mode = (pending, sliding)``: the held values
    (NaN: none) and the sliding mask, both shaped like ``σ``. One trajectory:
    vmap it for a batch.

    Returns ``(y5, y5 − y4, aux at (y, t), h_taken, mode)``; ``h_taken ≤ h``.
    """
    pending, sliding = mode
    s0, s1, s2 = switching(y, t, pending)
    leaves, tdef = jax.tree.flatten(s0)
    flat = lambda tree: jnp.concatenate([jnp.ravel(a) for a in tdef.flatten_up_to(tree)])
    sizes = [a.size for a in leaves]

    def unflat(vec):
        parts = jnp.split(vec, list(jnp.cumsum(jnp.asarray(sizes))[:-1])) if len(sizes) > 1 else [vec]
        return jax.tree.unflatten(tdef, [p.reshape(a.shape) for p, a in zip(parts, leaves)])

    s0, s1, s2, pend, slide = flat(s0), flat(s1), flat(s2), flat(pending), flat(sliding)
    dtype = jnp.result_type(s0)
    tiny = jnp.finfo(dtype).tiny
    on_surface = ~jnp.isnan(pend) & ~slide
    u0 = jnp.where(jnp.isnan(pend), jnp.sign(s0), pend)  # the signs s2 was evaluated with
    # A pending component starts on its surface, on the side of its new sign.
    r, c = _first_crossing(jnp.where(on_surface, u0 * tiny, s0), s1, s2, h)
    slide = slide | (on_surface & c & (r < h_switch_min))

    def filippov(b):
        # σ̈ = s2 + b (u − u0); for the sliding set S: σ̈_S = −ω² σ_S − 2ω σ̇_S, the others held.
        omega = 0.5 / jnp.maximum(h, h_switch_min)  # a round-off sliver of a step must not release it
        both = slide[:, None] & slide[None, :]
        m = jnp.where(both, b, jnp.eye(b.shape[0], dtype=dtype))
        du = jnp.linalg.solve(m, jnp.where(slide, -omega**2 * s0 - 2 * omega * s1 - s2, 0.0))
        u = u0 + jnp.where(slide, du, 0.0)
        u_held = jnp.clip(u, -1.0, 1.0)
        return s2 + b @ (u_held - u0), u_held, slide & (jnp.abs(u) <= 1.0)

    s2, u, still = jax.lax.cond(jnp.any(slide), filippov, lambda _: (s2, u0, slide), sign_gain)
    released = slide & ~still
    # Where each non-sliding component next crosses zero, with the signs now held.
    r, c = _first_crossing(jnp.where(on_surface | released, u * tiny, s0), s1, s2, h)
    c = c & ~still
    located = c & (r >= jnp.where(on_surface | released, h_switch_min, h_floor))
    h_sw = jnp.min(jnp.where(located, r, jnp.inf))
    h_taken = jnp.minimum(h, h_sw)
    # Not located, or a sign 0 held (v̄ = 0 with nowhere to go): sampled at the stages.
    signs = unflat(jnp.where((c & ~located & (r < h_taken)) | ((u == 0) & ~still), jnp.nan, u))
    k1, aux = f(y, t, signs)
    y1, e = _dp5_from(lambda y_, t_: f(y_, t_, signs), y, t, h_taken, k1, unroll)
    # Every component whose zero is the step's end (to round-off: symmetric teams switch together) flips.
    tie = 64 * jnp.finfo(dtype).eps * h_taken
    ends = located & (r <= h_taken + tie) & (h_sw <= h)
    pending = jnp.where(still, u, jnp.where(ends, -u, jnp.nan))
    return y1, e, aux, h_taken, (unflat(pending), unflat(still))


def _axpy(a, x, y):
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def rk4_step(f, y, t, h, barrier=None, unroll: bool = True):
    """One classical RK4 step; returns ``(y(t + h), aux at (y, t))``.

    ``barrier(t, k)``, if given, is applied to each stage derivative but the
    last (see :func:`fusion_barrier`; with ``unroll=False`` to the last too).
    ``unroll=False`` evaluates the three further stages in a loop
    (:func:`_rk4_from`).
    """
    bar = (lambda k: barrier(t, k)) if barrier else (lambda k: k)
    k1, aux = f(y, t)
    return _rk4_from(f, y, t, h, bar(k1), bar, unroll), aux


def _rk4_from(f, y, t, h, k1, bar, unroll: bool = True):
    """RK4 over ``h`` from ``y`` at ``t`` whose first stage ``k1`` is known.
    ``unroll=False`` evaluates the three further stages in a ``fori_loop``
    carrying the last stage and the weighted sum, so the compiled program
    holds ``f`` once, not three times (the same step to round-off). Which
    form is faster depends on the field (``benchmarks/RESULTS.md``, "RK4's
    stages in a loop"): each field says which it takes (``Field.unroll_rk4``); a
    ``vmap`` of one team's rollout (not :func:`mrmjax.rollout_batch`)
    batches one team's choice."""
    if not unroll:
        return _rk4_looped(f, y, t, h, k1, bar)
    k2, _ = f(_axpy(h / 2, k1, y), t + h / 2)
    k2 = bar(k2)
    k3, _ = f(_axpy(h / 2, k2, y), t + h / 2)
    k3 = bar(k3)
    k4, _ = f(_axpy(h, k3, y), t + h)
    incr = jax.tree.map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
    return _axpy(h, incr, y)


def _rk4_looped(f, y, t, h, k1, bar):
    """:func:`_rk4_from` with stages 2-4 in a ``fori_loop``: stage ``i`` is
    ``f(y + c_i h k_{i-1})`` with ``c = (1/2, 1/2, 1)``, added to the sum
    with weight 2, 2, 1; the barrier on each of them (the last one's too: it
    is carried). The nodes and weights are weakly typed scalars, so the step
    keeps the state's dtype whatever ``h`` is (a Python number, an integer)."""
    def stage(i, carry):
        k, total = carry
        last = i == 2
        c, w = jnp.where(last, 1.0, 0.5), jnp.where(last, 1.0, 2.0)
        k = bar(f(_axpy(c * h, k, y), t + c * h)[0])
        return k, jax.tree.map(lambda s, ki: s + w * ki, total, k)

    _, total = jax.lax.fori_loop(0, 3, stage, (k1, k1))
    return _axpy(h, jax.tree.map(lambda s: s / 6, total), y)


def _first_crossing(s0, s1, s2, h):
    """``(s, crosses)``: the first zero in ``[0, h]`` of the quadratic
    ``σ(s) = s0 + s1 s + s2 s²/2`` where it has one (a sign change over the
    step, or a dip across zero and back whose vertex lies inside it), from
    the closed form in its cancellation-free arrangement; elsewhere ``h``.
    Signs are compared, not multiplied (a product of two small values can
    flush to zero in float32)."""
    sig = lambda s: s0 + s * (s1 + 0.5 * s * s2)
    opposite = lambda a, b: ((a > 0) & (b < 0)) | ((a < 0) & (b > 0))
    vertex = jnp.clip(-s1 / jnp.where(s2 == 0, 1.0, s2), 0.0, h)
    end = jnp.where(opposite(s0, sig(h)), h, vertex)  # a bracket [0, end] of the first zero
    crosses = opposite(s0, sig(end))
    a = 0.5 * s2
    disc = jnp.maximum(s1 * s1 - 4 * a * s0, 0.0)
    q = -0.5 * (s1 + jnp.where(s1 >= 0, 1.0, -1.0) * jnp.sqrt(jnp.where(crosses, disc, 1.0)))
    q = jnp.where(q == 0, 1.0, q)
    roots = [s0 / q, jnp.where(a == 0, jnp.inf, q / jnp.where(a == 0, 1.0, a))]
    inside = [jnp.where((r >= 0) & (r <= end), r, jnp.inf) for r in roots]
    r = jnp.clip(jnp.minimum(*inside), 0.0, end)
    return jnp.where(crosses, r, h), crosses


def switched_rk4_step(f, switching, per_member, y, t, h, barrier=None, unroll: bool = True):
    """One RK4 step split at the first sign switch of the observer inside it.

    The observer's ``sgn(v̄)`` (8) jumps where a component of ``v̄`` crosses
    zero; an RK4 stage on the far side of the jump makes the step first
    order there. This step predicts each ``v̄`` over the step from its value
    and one-sided first two derivatives at the start (``switching(y, k1, t)
    -> (σ, σ̇, σ̈)``, exact for the sign held), takes the earliest zero ``s``
    per trajectory (``per_member`` reduces a tree shaped like ``σ`` to one
    value per trajectory: a scalar, or ``(B,)`` with the batch minor), and
    integrates RK4 over ``[t, t + s]`` with every sign held at its start
    value, then RK4 over ``[t + s, t + h]`` with the crossing components'
    signs held flipped and the others evaluated at each stage. Only that
    first switch is located: the switch changes the others' ``σ̈``, so their
    prediction is stale, and a further crossing later in the step (another
    component's, or the flipped one's coming back, as when the observer
    slides) is sampled by the stages or held, as plain RK4 would do.

    A component with ``v̄`` exactly 0 holds the sign it is moving towards
    (that of ``σ̇``; evaluated where ``σ̇`` is 0 too). The second sub-step
    runs (``lax.cond``) where any trajectory of the batch switches; a
    trajectory that does not keeps its first sub-step's result. Under
    ``vmap`` the ``cond`` becomes a ``select``: both sub-steps always run.

    ``f(y, t, signs)`` takes the held signs (shaped like ``σ``; NaN:
    evaluate); ``unroll`` as in :func:`_rk4_from`. Returns ``(y(t + h), aux
    at (y, t))``.
    """
    bar = (lambda k: barrier(t, k)) if barrier else (lambda k: k)
    k1, aux = f(y, t, None)
    k1 = bar(k1)
    s0, s1, s2 = switching(y, k1, t)
    leaves, tdef = jax.tree.flatten(s0)
    rates = tdef.flatten_up_to(s1)
    found = [_first_crossing(a, b, c, h) for a, b, c in zip(leaves, rates, tdef.flatten_up_to(s2))]
    roots, crosses = (jax.tree.unflatten(tdef, [x[i] for x in found]) for i in (0, 1))
    h_a = per_member(roots)
    held = jax.tree.map(lambda a, b: jnp.where(a != 0, jnp.sign(a), jnp.where(b != 0, jnp.sign(b), jnp.nan)), s0, s1)
    # Every component whose zero is the first (to round-off: symmetric teams switch together) flips.
    tie = 64 * jnp.finfo(jnp.result_type(h_a)).eps * h
    first = jax.tree.map(lambda c, r: c & (r <= h_a + tie), crosses, roots)
    flipped = jax.tree.map(lambda s, fst: jnp.where(fst, -s, jnp.nan), held, first)
    if barrier:  # materialise the split once (else XLA's CPU fusion recomputes it in every stage)
        h_a, held, flipped = barrier(t, (h_a, held, flipped))
    ff = lambda signs: (lambda y_, t_: f(y_, t_, signs))
    # Where some v̄ starts exactly at 0, k1 saw sgn(0) = 0, not the sign held: evaluate it again.
    on_zero = jnp.any(jnp.stack([jnp.any((a == 0) & (b != 0)) for a, b in zip(leaves, rates)]))
    k1 = jax.lax.cond(on_zero, lambda k: bar(f(y, t, held)[0]), lambda k: k, k1)
    y_a = _rk4_from(ff(held), y, t, h_a, k1, bar, unroll)

    def second(y_a):
        t_b, h_b = t + h_a, h - h_a
        k1b, _ = f(y_a, t_b, flipped)
        y_b = _rk4_from(ff(flipped), y_a, t_b, h_b, bar(k1b), bar, unroll)
        # A member without a switch keeps y_a exactly (its field at y_a never enters).
        return jax.tree.map(lambda b, a: jnp.where(h_b > 0, b, a), y_b, y_a)

    return jax.lax.cond(jnp.any(h_a < h), second, lambda y_a: y_a, y_a), aux


def tree_norm(x) -> jax.Array:
    return jnp.sqrt(sum(jnp.sum(jnp.square(leaf)) for leaf in jax.tree.leaves(x)))


def tree_finite(x) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree.leaves(x)]))


def spectral_radius(f, y, t, v, n: int):
    """``n`` power iterations of ``∂f/∂y`` from the unit pytree ``v``.

    Returns ``(ρ, v)``: the largest ``‖J v_k‖`` seen (an upper-leaning estimate
    that also copes with complex dominant pairs) and the last iterate.
    """
    fy = lambda y_: f(y_, t)[0]

    def it(_, carry):
        rho, v = carry
        _, u = jax.jvp(fy, (y,), (v,))
        nu = tree_norm(u)
        safe = jnp.where(nu > 0, nu, 1.0)
        v = jax.tree.map(lambda ui, vi: jnp.where(nu > 0, ui / safe, vi), u, v)
        return jnp.maximum(rho, nu), v

    rho0 = jnp.zeros((), jnp.result_type(*jax.tree.leaves(y)))
    return jax.lax.fori_loop(0, n, it, (rho0, v))


def segments(integrator: RK4, horizon: float, save_every: float) -> list[tuple[int, int, float]]:
    """The fixed-step plan: ``[(n_intervals, n_substeps, h), ...]`` covering the
    save grid of ``[0, horizon]``."""
    n_total = int(round(horizon / save_every))
    plan, start = [], 0
    for t_end, dt in tuple(integrator.schedule) + ((horizon, integrator.dt),):
        end = min(n_total, int(round(t_end / save_every)))
        if end > start:
            n_sub = max(1, math.ceil(save_every / dt - 1e-9))
            plan.append((end - start, n_sub, save_every / n_sub))
            start = end
    return plan
