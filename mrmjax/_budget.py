"""What a run will hold in memory, estimated from shapes before anything is
traced or compiled, and the budget it must fit (docs/scenarios.md, "Memory
budget").

A run's largest allocations are proportional to numbers a file gives: the
saved trajectory (saves × the bytes of one record), a sampled controller's
delay ring buffers (longest delay + 1 samples × N × the messages' widths), a
switching graph's sequence, the step and sample index arrays, and for a sweep
or the tuner those times the batch. :class:`Estimate` lists them; :func:`check`
raises :class:`BudgetError`, one line with the estimate, the budget and the
fix, when their sum is above the budget. The budget is ``MRMJAX_MEMORY_BUDGET``
(``"2GiB"``, ``"500MB"``, or bytes), a ``--memory-budget`` flag or a
``memory_budget=`` argument, else :data:`DEFAULT_FRACTION` of the available
memory (``MemAvailable`` of ``/proc/meminfo``; ``os.sysconf`` elsewhere).

The figures are estimates, not XLA's allocations: a carried buffer counts
twice (a scan's carry in and out), a stacked output twice (the scan's output
and the concatenated result); small arrays (parameters, one step's
intermediates) are left out.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re

from mrmjax._config import ScenarioError

#: The environment variable that sets the budget (``"2GiB"``, ``"500MB"``, bytes).
ENV = "MRMJAX_MEMORY_BUDGET"
#: The default budget, as a fraction of the available memory.
DEFAULT_FRACTION = 0.5
#: The most of a count that an int32 index holds (the sampled rollout's sample counter).
INT32_MAX = 2**31 - 1
#: A carried buffer is held twice (a scan's carry in and out); a stacked output
#: twice (the scan's output and the concatenation into the solution).
CARRY_COPIES = OUTPUT_COPIES = 2

_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9, "t": 10**12,
          "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


class BudgetError(ScenarioError):
    """A run whose estimated memory is above the budget, or whose counts
    (saves, samples, a delay) are beyond what a run can hold."""


def parse_size(value, what: str = ENV) -> int:
    """Bytes from a number or a string such as ``"2GiB"``, ``"500MB"``,
    ``"1e9"`` (decimal units ``kB, MB, GB, TB``, binary ``KiB, MiB, GiB,
    TiB``); :class:`BudgetError` naming ``what`` otherwise."""
    if isinstance(value, bool):
        value = None
    if isinstance(value, (int, float)):
        number, unit = value, ""
    else:
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", str(value)) if value else None
        number, unit = (float(m.group(1)), m.group(2).lower()) if m else (None, None)
    if number is None or unit not in _UNITS or not math.isfinite(number) or number <= 0:
        raise BudgetError(f"{what} = {value!r} is not a memory size; give bytes (e.g. 2000000000) or a number with "
                          "a unit: 500MB, 2GiB")
    return int(number * _UNITS[unit])


def available_memory() -> int | None:
    """The memory available to a new allocation: ``MemAvailable`` of
    ``/proc/meminfo``, else the physical memory by ``os.sysconf``; None if
    neither can be read."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


@dataclasses.dataclass(frozen=True)
class Budget:
    """A budget in bytes and where it came from (for the error's words)."""

    bytes: float
    source: str

    def describe(self) -> str:
        return f"{format_bytes(self.bytes)} ({self.source})"


def memory_budget(value=None) -> Budget:
    """The budget: ``value`` (bytes, a size string, a :class:`Budget`, or
    ``math.inf`` for none), else ``$MRMJAX_MEMORY_BUDGET``, else
    :data:`DEFAULT_FRACTION` of :func:`available_memory`."""
    if isinstance(value, Budget):
        return value
    if value is not None:
        if isinstance(value, float) and math.isinf(value) and value > 0:
            return Budget(math.inf, "no budget")
        return Budget(parse_size(value, "memory budget"), "--memory-budget / memory_budget")
    env = os.environ.get(ENV, "").strip()
    if env:
        return Budget(parse_size(env, ENV), ENV)
    avail = available_memory()
    if avail is None:
        return Budget(math.inf, "the available memory is unknown")
    return Budget(DEFAULT_FRACTION * avail, f"{DEFAULT_FRACTION:.0%} of the {format_bytes(avail)} available; "
                                            f"set {ENV} or --memory-budget")


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, three significant figures."""
    if not math.isfinite(n):
        return "unlimited"
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{int(n)} B"


@dataclasses.dataclass(frozen=True)
class Estimate:
    """What a run holds: ``parts``, ``(what, bytes, fix)`` each; the fix of
    the largest part is the one an error suggests."""

    what: str
    parts: tuple[tuple[str, float, str], ...]

    @property
    def total(self) -> float:
        return sum(b for _, b, _ in self.parts)

    def largest(self) -> tuple[str, float, str]:
        return max(self.parts, key=lambda p: p[1])


def check(estimate: Estimate, budget: Budget, error: type[Exception] = BudgetError) -> Estimate:
    """``estimate`` if its total is within ``budget``; else ``error`` with one
    line: the estimate, its largest parts, the budget and the fix."""
    total = estimate.total
    if total <= budget.bytes:
        return estimate
    shown = sorted(estimate.parts, key=lambda p: -p[1])[:3]
    parts = ", ".join(f"{w} = {format_bytes(b)}" for w, b, _ in shown if b > 0)
    raise error(f"{estimate.what}: the run would hold about {format_bytes(total)} ({parts}), above the memory budget "
                f"of {budget.describe()}; {estimate.largest()[2]}")


def check_count(count: float, limit: int, message: str, error: type[Exception] = BudgetError) -> None:
    """``error(message)`` when ``count`` is above ``limit``."""
    if count > limit:
        raise error(message)


# -- the pieces of a run ----------------------------------------------------------------
def record_numbers(n: int, n_x: int, n_q: int, n_d: int, n_k: int, tau_max: bool) -> int:
    """The numbers of one saved record (:func:`mrmjax.network._system.records`):
    ``X0, Xd0`` (n_x each), per agent ``X, vhat`` (n_x), ``q, qd, tau`` (n_q),
    ``ahat_d`` (n_d), ``ahat_k`` (n_k), with torque limits ``tau_applied`` (n_q)."""
    return 2 * n_x + n * (2 * n_x + (4 if tau_max else 3) * n_q + n_d + n_k)


def state_numbers(n: int, n_x: int, n_q: int, n_d: int, n_k: int) -> int:
    """A bound on the numbers of a :class:`mrmjax.State`: the plant's ``q, qd``
    and the largest of the paper's laws' states, the observer (8) feeding
    (43): ``qd_mr`` (n_q), ``vhat, xi, z`` (n_x), ``ahat_d, ahat_k``, ``W``
    (n_x × n_k), per agent."""
    return n * (3 * n_q + 3 * n_x + n_d + n_k + n_x * n_k)


def message_count(law) -> int:
    """Messages each agent broadcasts per sample (:attr:`mrmjax.laws.Law.messages`;
    ``law`` a law or a scenario's name for one), each taken n_x wide."""
    from mrmjax.laws import resolve

    return max(1, len(resolve(law).messages))


def ring_numbers(buffer: int, n: int, n_x: int, controller: str) -> int:
    """The numbers of a sampled controller's network memory (:class:`mrmjax.solvers._sampled.Comms`):
    ``sent`` (buffer, N, n_x) and ``last`` (N, N, n_x) per message."""
    return message_count(controller) * (buffer * n * n_x + n * n * n_x)


def switch_bound(g: dict, horizon: float, save_every: float) -> int:
    """The most switches of ``[graph]`` over the horizon: a schedule's entries
    (given), random switching at most one per ``max(dwell, save_every)``."""
    sw = g.get("switching")
    if not isinstance(sw, dict):
        return 0
    dwell = sw.get("dwell")
    if not (isinstance(dwell, (int, float)) and not isinstance(dwell, bool) and dwell > 0):
        return 0  # the scenario's own check names the key
    return int(horizon / max(float(dwell), save_every)) + 1


def scenario_estimate(*, n: int, robot, controller: str, itemsize: int, horizon: float, save_every: float,
                      integrator, tau_max: bool, sampling, switches: int = 0,
                      budget: Budget | None = None) -> Estimate:
    """The :class:`Estimate` of simulating one scenario (shapes only); with
    ``budget``, the saved trajectory's fix names a save_every that fits."""
    from mrmjax.solvers._integrate import RK4

    n_x, n_q, n_d, n_k = robot.n_x, robot.n_q, robot.n_d, robot.n_k
    saves = round(horizon / save_every) + 1
    rec = record_numbers(n, n_x, n_q, n_d, n_k, tau_max) * itemsize
    parts = [("saved trajectory", float(saves) * rec * OUTPUT_COPIES, ""),
             ("state", state_numbers(n, n_x, n_q, n_d, n_k) * itemsize * CARRY_COPIES, "simulate fewer agents")]
    if switches:
        parts.append((f"switching graphs (up to {switches:.3g})", float(switches) * (n * n + n + 1) * itemsize,
                      "lengthen graph.switching.dwell or shorten the horizon"))
    if sampling is not None:
        samples = round(horizon / sampling.period)
        ring = ring_numbers(sampling.buffer, n, n_x, controller) * itemsize * CARRY_COPIES
        parts.append((f"delay ring buffers ({sampling.buffer} samples)", float(ring),
                      "shorten implementation.delay (the ring holds the longest delay + 1 samples)"))
        parts.append((f"sample index ({samples:.3g} samples)", float(samples) * 4,
                      "raise implementation.control_period or shorten the horizon"))
    elif isinstance(integrator, RK4):
        dt = min([integrator.dt] + [h for _, h in integrator.schedule])
        per = max(1, math.ceil(save_every / dt - 1e-9))
        parts.append((f"RK4 step index ({per:.3g} steps per save)", float(per) * itemsize + saves * itemsize,
                      "raise integrator.dt (or the schedule's steps)"))
    parts[0] = (f"saved trajectory {saves:.4g} saves × {format_bytes(rec)} × {OUTPUT_COPIES}", parts[0][1],
                save_fix(horizon, save_every, rec * OUTPUT_COPIES, sum(p[1] for p in parts[1:]), budget))
    return Estimate(f"horizon = {horizon:g} s, save_every = {save_every:g} s", tuple(parts))


def save_fix(horizon: float, save_every: float, per_save: float, other: float, budget: Budget | None,
             keys: tuple[str, str] = ("save_every", "horizon")) -> str:
    """How to shrink a saved trajectory of ``per_save`` bytes a save: the
    ``save_every`` at which it fits beside ``other`` bytes, if it can."""
    fix = f"raise {keys[0]} or shorten the {keys[1]} (horizon / save_every + 1 saves)"
    if budget is None or not math.isfinite(budget.bytes) or budget.bytes <= other + 2 * per_save:
        return fix
    n_fit = int((budget.bytes - other) // per_save) - 1
    return f"{fix}: save_every ≥ {horizon / n_fit:.3g} s fits"


def check_team(n: int, budget: Budget, itemsize: int = 8, key: str = "graph.n_agents") -> None:
    """Before any (N, N) array is built: the graph matrices of ``n`` agents
    (adjacency, H, the messages' copies) within ``budget``."""
    est = Estimate(f"{key} = {n}", ((f"{n} × {n} graph matrices", float(n) * n * itemsize * 4,
                                     f"give fewer agents ({key})"),))
    check(est, budget)
