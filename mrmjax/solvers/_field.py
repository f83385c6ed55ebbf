"""Which field a network gets: :func:`system_for`, the one place that picks
a :class:`~mrmjax.network._system.System` (:mod:`mrmjax.network._system` says what that is):
a law's registered fast implementation on its robot where one applies
(:func:`implementation`), else the generic pipeline.
"""

from __future__ import annotations

import jax

from mrmjax.network._system import Aux, MinorField, Params, State, StateField, System
from mrmjax.laws import _c29_planar

#: The registered implementations: modules with ``applies(params)`` and
#: ``system(params, hand_vjp)``, each a law on a robot in closed form, the
#: same field as the generic pipeline to round-off (tests/test_closed_form.py).
REGISTERED = (_c29_planar,)


def implementation(params: Params) -> System | None:
    """The registered fast :class:`System` of ``params`` (its law on its
    robot), or None for the generic pipeline. ``params.implementation``:
    ``"auto"`` (the default) takes one where one applies, its batched field
    with a hand-written reverse-mode derivative where it has one;
    ``"jax_vjp"`` the same with JAX's own derivatives (for ``jax.jvp``
    through a batch); ``"generic"`` never."""
    if params.implementation == "generic":
        return None
    for impl in REGISTERED:
        if impl.applies(params):
            return impl.system(params, hand_vjp=params.implementation == "auto")
    return None


def system_for(params: Params) -> System:
    """The :class:`System` of ``params``: a registered implementation of its
    law on its robot (:func:`implementation`; ``Params.implementation``
    chooses), else the generic pipeline, on the State for adaptive steps and
    component-major (:mod:`mrmjax.network._minor`) for fixed steps and batches."""
    fast = implementation(params)
    if fast is not None:
        return fast
    # An adaptive step holds the generic field once, its stages in a loop
    # (benchmarks/RESULTS.md: it compiles faster and runs as fast).
    generic = StateField(params, unroll=False)
    return System(state=generic, fixed=MinorField(params),
                  batched=lambda batch_params: MinorField(params, True, batch_params))


def evaluate(params: Params, state: State, t: jax.Array, signs=None) -> tuple[State, Aux]:
    """The vector field and what it computes on the way: ``(dstate/dt, aux)``
    (:func:`system_for`'s choice). ``signs`` (N, n_x), if given, holds the
    law's ``sgn`` at its values that are not NaN. A
    :class:`~mrmjax.SwitchingGraph` is taken at its graph in force at ``t``."""
    params = params.replace(graph=params.graph.active(t))
    return system_for(params).state.rates(state, t, signs)


def vector_field(params: Params, state: State, t: jax.Array) -> State:
    """``dstate/dt = f(params, state, t)`` for the whole network."""
    return evaluate(params, state, t)[0]
