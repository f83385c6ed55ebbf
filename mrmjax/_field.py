"""Which field a network gets: :func:`system_for`, the one place that picks
a :class:`~mrmjax._system.System` (:mod:`mrmjax._system` says what that is):
a law's registered fast implementation on its robot where one exists
(:func:`mrmjax.laws.implementation`), else the generic pipeline.
"""

from __future__ import annotations

import jax

from mrmjax import laws
from mrmjax._system import Aux, MinorField, Params, State, StateField, System


def system_for(params: Params) -> System:
    """The :class:`System` of ``params``: a registered implementation of its
    law on its robot (:func:`mrmjax.laws.implementation`; ``Params.implementation``
    chooses), else the generic pipeline, on the State for adaptive steps and
    component-major (:mod:`mrmjax._minor`) for fixed steps and batches.
    Arms at base rotations (``Params.base_rotation``) take the generic
    pipeline, the one place that applies them."""
    fast = laws.implementation(params) if params.base_rotation is None else None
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
