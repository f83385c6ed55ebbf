"""Checkpoint schedules from a memory budget (mrmjax/solvers/_checkpoint.py): pure
Python, nothing compiles. The gradient's agreement under two schedules is in
tests/test_tune.py."""

from mrmjax.solvers._checkpoint import SegmentPlan, minimal_plan, peak_bytes, plan_segments

S, R = 100, 3_000  # bytes of a step's kept input and of its VJP residuals


def test_budget_picks_the_fewest_recomputations_that_fit():
    """400 intervals of 50 steps: every step's state (20,000 states) when it
    fits; else, one recomputation more, each interval and step (400 + 50
    states), or blocks of 3 intervals and each step (133 blocks + the
    remainder's 50 steps + one block's 150 steps); else the least memory,
    blocks of ⌊√400⌋ = 20 intervals (20 + 20 + 50 states)."""
    seg = [(400, 50)]
    every_step = 400 * 50 * S + R
    per_interval = 400 * S + 50 * S + R
    blocks_of_steps = 133 * S + 50 * S + 3 * 50 * S + R
    three = 20 * S + 20 * S + 50 * S + R
    assert plan_segments(seg, S, R, every_step) == [SegmentPlan(step=True, interval=False)]
    assert peak_bytes(seg, [SegmentPlan(True, False)], S, R) == every_step
    assert plan_segments(seg, S, R, every_step - 1) == [SegmentPlan(step=True, interval=True)]  # no block level
    assert peak_bytes(seg, [SegmentPlan(True, True)], S, R) == per_interval
    assert plan_segments(seg, S, R, per_interval - 1) == [SegmentPlan(step=True, interval=False, block=3)]
    assert peak_bytes(seg, [SegmentPlan(True, False, 3)], S, R) == blocks_of_steps
    assert plan_segments(seg, S, R, blocks_of_steps - 1) == [SegmentPlan(step=True, interval=True, block=20)]
    assert plan_segments(seg, S, R, 1) == [minimal_plan(400)]
    assert peak_bytes(seg, [minimal_plan(400)], S, R) == three
    assert [p.recomputations for p in (SegmentPlan(True, False), SegmentPlan(True, True), minimal_plan(400))] == [1, 2, 3]


def test_budget_is_shared_by_the_segments():
    """Every segment's stored states are held together: with room for one
    segment's every-step states, the one of more steps gets them."""
    segs = [(100, 400), (1_000, 10)]  # 40,000 and 10,000 steps
    fits_first = 40_000 * S + 1_000 * S + 10 * S + R
    plans = plan_segments(segs, S, R, fits_first)
    assert plans == [SegmentPlan(True, False), SegmentPlan(True, True)]
    assert peak_bytes(segs, plans, S, R) == fits_first
    assert plan_segments(segs, S, R, 1e12) == [SegmentPlan(True, False)] * 2
