"""Checkpoint schedules of the fixed-step RK4 rollout's reverse-mode gradient,
chosen from a memory budget.

A fixed-step rollout is a scan over save intervals of scans over RK4 steps
(:func:`mrmjax.solvers._integrate.segments`: one such pair per segment of the step
schedule). Its backward pass can keep, per step, every stage intermediate the
step's transpose needs (its *residuals*, ``r`` bytes) or only the step's input
state (``s`` bytes) and recompute the step; likewise per save interval and per
block of save intervals. Each level of rematerialisation costs one more
forward evaluation of the steps under it and divides what must be held.

:class:`SegmentPlan` is one segment's choice; :func:`plan_segments` picks, for
every segment together, the fewest recomputations whose estimated peak fits
the budget (the stored states of every segment are held at once; the working
set of one segment's backward pass at a time), always rematerialising the
step (keeping residuals is slower, see :func:`_options`). With no plan
fitting, the one of least estimated memory (for a long segment: blocks of
about ``√n`` intervals, each interval, each step, as without a budget).
"""

from __future__ import annotations

import dataclasses
import itertools
import math


@dataclasses.dataclass(frozen=True)
class SegmentPlan:
    """How one segment of ``n`` save intervals of ``m`` RK4 steps is
    checkpointed.

    Attributes:
      step: each RK4 step rematerialised (its input kept, not its residuals).
      interval: each save interval rematerialised (its input state kept).
      block: save intervals per rematerialised block (0: no block level).
    """

    step: bool
    interval: bool
    block: int = 0

    @property
    def recomputations(self) -> int:
        """Forward evaluations of each step beyond the forward pass's own."""
        return int(self.step) + int(self.interval) + int(self.block > 0)

    def describe(self) -> str:
        levels = ([f"blocks of {self.block} intervals"] if self.block else []) + (
            ["each interval"] if self.interval else []) + (["each step"] if self.step else [])
        return "remat " + ", ".join(levels) if levels else "no remat (every step's residuals stored)"


def minimal_plan(n: int) -> SegmentPlan:
    """The least-memory plan: three levels, blocks of ``⌊√n⌋`` intervals
    (``RK4(checkpoint=True)`` without a budget)."""
    return SegmentPlan(step=True, interval=True, block=max(1, math.isqrt(n)))


def _memory(n: int, m: int, s: int, r: int, step: bool, interval: bool, block: int) -> tuple[int, int]:
    """``(stored, working)`` bytes of one segment's backward pass: what its
    forward pass leaves for the backward pass (held until the segment's
    backward pass is done) and the most its own backward pass adds."""
    per_step = s if step else r  # what the steps of one interval's forward keep
    per_interval = s if interval else m * per_step  # what one interval keeps at the level above it
    inner = (m * per_step if interval else 0) + (r if step else 0)  # one interval's backward, below its store
    if not block:
        return n * per_interval, inner
    n_main = n - n % block
    stored = (n_main // block) * s + (n % block) * per_interval
    return stored, block * per_interval + inner


def _options(n: int, m: int, s: int, r: int) -> list[SegmentPlan]:
    # Every step rematerialised: on the CPU, a forward pass that writes every
    # step's residuals costs more than recomputing them in the backward pass
    # (benchmarks/RESULTS.md, "Where the gradient's time goes"), so a plan
    # that keeps residuals is never the faster one, whatever memory it gets.
    out = []
    for step, interval in ((True, False), (True, True)):
        per_interval = s if interval else m * (s if step else r)
        b = max(1, min(n, round(math.sqrt(n * s / max(per_interval, 1)))))  # √(n s / per-interval) balances the two
        # A block of one interval is the interval level; one of every interval, no level.
        for block in (0, b) if 1 < b < n else (0,):
            out.append(SegmentPlan(step, interval, block))
    return out


def plan_segments(segments: list[tuple[int, int]], state_bytes: int, residual_bytes: int,
                  budget_bytes: float) -> list[SegmentPlan]:
    """One :class:`SegmentPlan` per ``(n_intervals, n_substeps)`` segment: the
    fewest recomputed steps (summed over the rollout) whose estimated peak,
    every segment's stored states plus the largest working set, is within
    ``budget_bytes``; among those, the fewest block levels, then the least
    memory. ``state_bytes``: what a
    rematerialised step keeps (its input); ``residual_bytes``: what a step
    that is not rematerialised keeps (its transpose's residuals)."""
    s, r = int(state_bytes), int(residual_bytes)
    per_seg = []
    for n, m in segments:
        opts = []
        for p in _options(n, m, s, r):
            stored, working = _memory(n, m, s, r, p.step, p.interval, p.block)
            opts.append((p, stored, working, n * m * p.recomputations))
        per_seg.append(opts)
    def key(combo):
        # Within the budget: fewest recomputed steps, then fewest block levels (a
        # short block's scan is unrolled by XLA: 38 s of compile against 23 s
        # for blocks of 3 intervals at 20 s), then least memory.
        peak = sum(o[1] for o in combo) + max(o[2] for o in combo)
        fits = peak <= budget_bytes
        return (not fits, sum(o[3] for o in combo) if fits else 0, sum(o[0].block > 0 for o in combo) if fits else 0, peak)

    if math.prod(len(o) for o in per_seg) <= 4096:  # every combination
        return [o[0] for o in min(itertools.product(*per_seg), key=key)]
    # Many segments: the longest first, each the cheapest that fits with the rest at least memory.
    least = [min(o, key=lambda x: x[1] + x[2]) for o in per_seg]
    chosen = list(least)
    for i in sorted(range(len(per_seg)), key=lambda i: -segments[i][0] * segments[i][1]):
        chosen[i] = min(per_seg[i], key=lambda o: key(chosen[:i] + [o] + chosen[i + 1:]))
    return [o[0] for o in chosen]


def peak_bytes(segments: list[tuple[int, int]], plans: list[SegmentPlan], state_bytes: int,
               residual_bytes: int) -> int:
    """The estimated peak of the backward pass under ``plans``."""
    mem = [_memory(n, m, int(state_bytes), int(residual_bytes), p.step, p.interval, p.block)
           for (n, m), p in zip(segments, plans)]
    return sum(a for a, _ in mem) + max(b for _, b in mem)
