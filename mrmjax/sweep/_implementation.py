"""A sweep's ``[implementation]`` table: control periods, delays, losses,
noise levels and quantization drawn per scenario (spec section 10).

Each entry is a distribution, written as the rest of a sweep file writes them:
a number (fixed), ``[low, high]`` (uniform; whole numbers for delays), or an
inline table, ``{choice = [a, b, ...]}`` (uniform over the list) or
``{log_uniform = [low, high]}`` (``low > 0``; periods and noise levels).

One compiled program serves every drawn value: the plant steps at the fixed
``plant_step`` (the tick of :class:`mrmjax.Sampling`, one RK4 step per tick),
a control period is a whole number ``m`` of ticks (``ticks_per_sample``, an
array leaf), the delays, losses and noise levels are array leaves, and the
ring buffer's length is set by the largest delay the distribution allows (the
one static value a draw touches). The values are drawn from their own stream
of the scenario's key (``fold_in(key, 1)``), so a sweep with this table runs
the same teams as the same file without it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mrmjax._config import is_int as _is_int, is_number as _is_num
from mrmjax import FILTER_UPDATES, SENSOR_SIGNALS as SIGNALS, Sampling
from mrmjax.laws import CONTROLLERS, resolve
from mrmjax.sweep._errors import SweepError

#: The drawn keys, in the order they take their uniforms; ``True``: whole numbers of samples.
DRAWN = {"control_period": False, "delay": True, "leader_delay": True, "loss": False, "noise_q": False,
         "noise_dq": False, "noise_X": False, "noise_dX": False, "quantization_q": False}
#: Every key of the table.
KEYS = ("plant_step", "filter_update", *DRAWN)
#: The per-scenario column of each drawn key (``impl_seed``: the noise and loss key's seed).
COLUMN = "impl_{}"


@dataclasses.dataclass(frozen=True)
class Dist:
    """One entry: ``kind`` in ``fixed, uniform, choice, log_uniform``;
    ``values`` the number, the bounds or the list. A control period's values
    are whole numbers of plant steps, a delay's whole numbers of samples."""

    kind: str
    values: tuple
    integer: bool = False

    @property
    def high(self) -> float:
        return max(self.values)

    def draw(self, rand) -> jax.Array:
        """The value of one scenario from the :class:`~mrmjax.sweep._sample._Uniforms`
        ``rand`` (a fixed value takes no uniform)."""
        if self.kind == "fixed":
            return jnp.asarray(self.values[0], jnp.int32 if self.integer else jnp.float64)
        if self.kind == "choice":
            return jnp.asarray(self.values, jnp.int32 if self.integer else jnp.float64)[
                rand.integer(0, len(self.values) - 1)]
        lo, hi = self.values
        if self.kind == "uniform":
            return rand.integer(round(lo), round(hi)) if self.integer else rand.uniform(lo, hi)
        x = jnp.exp(rand.uniform(math.log(lo), math.log(hi)))  # log_uniform
        return jnp.clip(jnp.round(x), lo, hi).astype(jnp.int32) if self.integer else x


class _Uniforms:
    """Consecutive slices of one ``U[0, 1)`` vector: a scenario makes a single
    ``jax.random.uniform`` call (short to compile) and every draw takes its
    share in a fixed order. With ``u = None`` it only counts (and yields zeros)."""

    def __init__(self, u: jax.Array | None):
        self.u, self.used = u, 0

    def take(self, shape: tuple = ()) -> jax.Array:
        size = math.prod(shape)
        out = jnp.zeros(shape) if self.u is None else self.u[self.used:self.used + size].reshape(shape)
        self.used += size
        return out

    def uniform(self, lo, hi, shape: tuple = ()) -> jax.Array:
        return lo + (hi - lo) * self.take(shape)

    def integer(self, lo: int, hi: int) -> jax.Array:
        """Uniform on ``lo..hi`` inclusive."""
        return jnp.clip(lo + jnp.floor(self.take() * (hi - lo + 1)).astype(jnp.int32), lo, hi)

    def permutation(self, n: int) -> jax.Array:
        return jnp.argsort(self.take((n,)))


def _dist(name: str, value, *, integer: bool, low: float, high: float, what: str) -> Dist:
    """The :class:`Dist` of ``implementation.name`` (values checked in [low, high])."""
    forms = ("a number (fixed), [low, high] (uniform), {choice = [a, b, ...]} or {log_uniform = [low, high]}")
    if _is_num(value):
        kind, values = "fixed", (value,)
    elif isinstance(value, list):
        if len(value) != 2 or not all(map(_is_num, value)):
            raise SweepError(f"implementation.{name} = {value!r}: a list is [low, high]; give {forms}")
        kind, values = "uniform", tuple(value)
    elif isinstance(value, dict) and len(value) == 1 and next(iter(value)) in ("choice", "log_uniform"):
        kind, values = next(iter(value.items()))
        if not isinstance(values, list) or not values or not all(map(_is_num, values)) or (
                kind == "log_uniform" and len(values) != 2):
            raise SweepError(f"implementation.{name} = {value!r}: {kind} takes "
                             f"{'[a, b, ...]' if kind == 'choice' else '[low, high]'}, numbers")
        values = tuple(values)
    else:
        raise SweepError(f"implementation.{name} = {value!r} must be {forms}")
    if not all(math.isfinite(v) for v in values):
        raise SweepError(f"implementation.{name} = {value!r} is not finite")
    if kind in ("uniform", "log_uniform") and values[0] > values[1]:
        raise SweepError(f"implementation.{name} = {value!r}: low must be ≤ high")
    if kind == "log_uniform" and values[0] <= 0:
        raise SweepError(f"implementation.{name} = {value!r}: log_uniform needs low > 0 (use [low, high] to include 0)")
    if integer and not all(_is_int(v) or float(v).is_integer() for v in values):
        raise SweepError(f"implementation.{name} = {value!r} counts {what}: whole numbers only")
    bad = [v for v in values if not low <= v <= high]
    if bad:
        raise SweepError(f"implementation.{name} = {value!r}: {bad[0]!r} is outside [{low:g}, {high:g}] ({what})")
    return Dist(kind, tuple(round(v) if integer else float(v) for v in values), integer)


def parse(cfg: dict, raw: dict) -> dict:
    """The validated table of a sweep's merged configuration ``cfg`` (``raw``: the file as written):
    ``{"plant_step": h, "filter_update": ..., "dists": {key: Dist}}``, the
    control period's :class:`Dist` in plant steps. Raises
    :class:`~mrmjax.sweep.SweepError` naming the key."""
    table = cfg["implementation"]
    if not isinstance(table, dict):
        raise SweepError(f"'implementation' must be a table ([implementation]), got {type(table).__name__}")
    for key in table:
        if key not in KEYS:
            hint = {"seed": "each scenario's noise and loss key is drawn from the sweep's seed (column impl_seed)",
                    "substeps": "the plant takes one RK4 step of plant_step per tick; periods are whole numbers of "
                                "plant steps",
                    "tau_max": "torque limits are not drawn in sweeps yet"}.get(key, "")
            raise SweepError(f"unknown key 'implementation.{key}'; known keys here: {', '.join(sorted(KEYS))}"
                             + (f" ({hint})" if hint else ""))
    for key in ("plant_step", "control_period"):
        if key not in table:
            raise SweepError(f"implementation.{key} is missing: " + (
                "the plant's fixed RK4 step (s); every control period is a whole number of them" if key == "plant_step"
                else "the control period T_s (s), fixed or drawn; omit [implementation] for the continuous model"))
    h = table["plant_step"]
    if not _is_num(h) or not math.isfinite(h) or h <= 0:
        raise SweepError(f"implementation.plant_step = {h!r} must be a number of seconds > 0")
    whole = lambda x: abs(x - round(x)) <= 1e-9 * max(1.0, abs(x)) and round(x) >= 1
    for key in ("horizon", "save_every"):
        if not whole(cfg[key] / h):
            raise SweepError(f"{key} = {cfg[key]} must be a whole multiple of implementation.plant_step = {h}")
    if "integrator" in raw:
        raise SweepError("[integrator] does not apply to a sweep with [implementation]: the plant takes fixed RK4 "
                         "steps of implementation.plant_step; drop the [integrator] table")
    filt = table.get("filter_update", "euler")
    if filt not in FILTER_UPDATES:
        raise SweepError(f"implementation.filter_update = {filt!r}; use 'euler' (default) or 'exact'")
    law = resolve(cfg["controller"], observer=cfg.get("observer", {}).get("name"))
    if filt == "exact" and not law.exact_filters:
        with_filters = ", ".join(k for k in CONTROLLERS if resolve(k).exact_filters)
        raise SweepError(f"implementation.filter_update = 'exact' applies to controller {with_filters} (a law with "
                         f"linear filters), not {law.name}; drop it")
    period = table["control_period"]
    p = _dist("control_period", period, integer=False, low=h * (1 - 1e-9), high=math.inf,
              what=f"seconds ≥ plant_step = {h}")
    ticks = [v / h for v in p.values]
    if not all(whole(m) for m in ticks):
        raise SweepError(f"implementation.control_period = {period!r}: every period (a bound of a range too) must be "
                         f"a whole multiple of implementation.plant_step = {h}")
    dists = {"control_period": Dist(p.kind, tuple(round(m) for m in ticks), integer=True)}
    for key in DRAWN:
        if key == "control_period" or key not in table:
            continue
        integer = DRAWN[key]
        if key.startswith("noise_") or key == "quantization_q":
            signal, shown = SIGNALS[key]
            if signal not in law.reads:
                raise SweepError(f"implementation.{key}: controller {cfg['controller']} does not read {shown}; "
                                 "drop the key")
        dists[key] = _dist(key, table[key], integer=integer, low=0.0, high=1.0 if key == "loss" else math.inf,
                           what={"delay": "whole samples ≥ 0", "leader_delay": "whole samples ≥ 0",
                                 "loss": "a probability"}.get(key, "a standard deviation ≥ 0" if key != "quantization_q"
                                                               else "an encoder step ≥ 0 (rad)"))
    return {"plant_step": float(h), "filter_update": filt, "dists": dists}


def draw(impl: dict, key) -> dict:
    """One scenario's drawn values, ``{column: scalar}`` (:data:`COLUMN`):
    the control period in seconds and in plant steps (``impl_ticks``), each
    drawn key, and ``impl_seed``, a uint32 for the scenario's
    ``PRNGKey`` of noise and loss (its own stream of ``key``)."""

    dists = impl["dists"]

    def values(rand):
        out = {name: d.draw(rand) for name, d in dists.items()}
        out["ticks"] = out.pop("control_period")
        return out

    count = _Uniforms(None)
    jax.eval_shape(lambda: values(count))
    out = values(_Uniforms(jax.random.uniform(jax.random.fold_in(key, 1), (max(count.used, 1),), jnp.float64)))
    out["control_period"] = out["ticks"].astype(jnp.float64) * impl["plant_step"]
    out["seed"] = jax.random.bits(jax.random.fold_in(key, 2), (), jnp.uint32)
    return {COLUMN.format(k): v for k, v in out.items()}


def sampling_of(impl: dict, values: dict, n: int, dtype=jnp.float64) -> Sampling:
    """The :class:`mrmjax.Sampling` of one scenario's drawn ``values``
    (:func:`draw`), inside jit: the tick ``plant_step``, one plant sub-step
    per tick, ``ticks_per_sample`` the drawn period; a delay or loss the same
    on every edge; a key absent from the table absent here."""
    dists = impl["dists"]
    get = lambda k: values[COLUMN.format(k)] if k in dists else None
    delay, loss, lead = get("delay"), get("loss"), get("leader_delay")
    return Sampling(
        key=jax.random.PRNGKey(values[COLUMN.format("seed")]),
        **{k: None if get(k) is None else jnp.asarray(get(k), dtype)
           for k in SIGNALS},  # the sensors' noises and the joints' quantisation
        delay=None if delay is None else jnp.full((n, n), delay, jnp.int32),
        loss=None if loss is None else jnp.full((n, n), loss, dtype),
        leader_delay=None if lead is None else jnp.full((n,), lead, jnp.int32),
        ticks_per_sample=values[COLUMN.format("ticks")].astype(jnp.int32),
        period=impl["plant_step"], substeps=1, filter_update=impl["filter_update"],
        buffer=1 if delay is None else int(dists["delay"].high) + 1)


def alone(impl: dict, values: dict, n: int, controller: str):
    """The same scenario's settings for :func:`mrmjax.sampling` (NumPy
    values in): ``(control_period, kwargs)``, the plant's sub-steps the
    period's plant steps (so :func:`mrmjax.simulate` runs it with the same
    plant step)."""
    dists = impl["dists"]
    v = {k: np.asarray(values[COLUMN.format(k)]).item() for k in (*dists, "seed", "ticks")}
    kw = {k: v[k] for k in dists if k != "control_period"}
    kw.update(substeps=int(v["ticks"]), filter_update=impl["filter_update"], seed=int(v["seed"]))
    return float(v["ticks"]) * impl["plant_step"], kw
