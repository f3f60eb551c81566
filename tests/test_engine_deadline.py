"""Anytime decisions: deadline settings, the loop's deadlines and chunk sizing on a fake
clock (no timing assertions: the clock is the test's)."""

from __future__ import annotations

import math

import pytest
from tvflow.engine._deadline import (
    DEADLINE_MISS_S,
    SAFETY,
    WorkBudget,
    deadline_setting,
    effective_deadline,
    plan_deadline,
    serial_deadline,
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_deadline_setting_accepts_auto_off_and_seconds():
    assert deadline_setting("auto") == "auto"
    assert deadline_setting("off") == "off"
    assert deadline_setting(0.05) == 0.05
    for bad in ("soon", 0, -1.0, math.inf, True, None):
        with pytest.raises(ValueError, match="deadline"):
            deadline_setting(bad)
    with pytest.raises(ValueError, match=r"got 'aut' \(did you mean 'auto'\?\)$"):
        deadline_setting("aut")
    with pytest.raises(ValueError, match=r"^ControllerParams.deadline must be > 0 s .*got -1.0$"):
        deadline_setting(-1.0)


def test_loop_deadlines():
    # serial: T − d − reserve, at least the reserve
    assert serial_deadline(10.0, period=0.2, scan=0.1, reserve=0.02) == pytest.approx(10.08)
    assert serial_deadline(10.0, period=0.2, scan=0.2, reserve=0.02) == pytest.approx(10.02)
    # pipelined: the plan made during the scan has until the next frame less the reserve
    assert plan_deadline(5.0, period=0.2, reserve=0.02) == pytest.approx(5.18)
    # the setting: off = none, auto = the loop's, seconds = from the decision's start
    assert effective_deadline("off", 3.0, start=1.0) is None
    assert effective_deadline("auto", 3.0, start=1.0) == 3.0
    assert effective_deadline("auto", None, start=1.0) is None
    assert effective_deadline(0.5, 3.0, start=1.0) == 1.5


def test_work_budget_without_deadline_gives_what_is_asked():
    b = WorkBudget(None, first=10)
    assert b.next_chunk(5000) == 5000
    b.done(5000)
    assert b.next_chunk(7) == 7 and not b.missed()


def test_work_budget_sizes_chunks_to_the_measured_cost():
    clock = FakeClock()
    b = WorkBudget(clock.t + 1.0, first=100, clock=clock)
    assert b.next_chunk(10_000) == 100  # the first chunk is small: no estimate yet
    clock.t += 0.01  # 100 units took 10 ms: 1e-4 s per unit
    b.done(100)
    n = b.next_chunk(100_000)
    assert abs(n - 0.99 / (SAFETY * 1e-4)) <= 1  # what fits in the 0.99 s left
    clock.t += n * 1e-4
    b.done(n)
    assert abs(b.next_chunk(100_000) - (1.0 - 0.01 - n * 1e-4) / (SAFETY * 1e-4)) <= 1
    clock.t = b.deadline + 0.001
    assert b.next_chunk(100_000) == 0  # past the deadline: stop
    assert not b.missed()
    clock.t = b.deadline + DEADLINE_MISS_S + 0.001
    assert b.missed()


def test_work_budget_follows_a_slower_machine_at_once():
    clock = FakeClock()
    b = WorkBudget(clock.t + 1.0, first=100, seconds_per_unit=1e-4, clock=clock)
    n = b.next_chunk(100_000)
    assert abs(n - 0.5 / (SAFETY * 1e-4)) <= 1  # a carried estimate: half of what fits
    clock.t += n * 2e-4  # twice as slow as the carried estimate
    b.done(n)
    assert b.cost == pytest.approx(2e-4)  # the larger cost wins at once
    assert abs(b.next_chunk(100_000) - (1.0 - n * 2e-4) / (SAFETY * 2e-4)) <= 1


def test_work_budget_first_chunk_shrinks_to_a_short_deadline():
    clock = FakeClock()
    b = WorkBudget(clock.t + 0.01, first=1000, least=8, seconds_per_unit=1e-4, clock=clock)
    assert abs(b.next_chunk(10_000) - 0.01 / (2 * SAFETY * 1e-4)) <= 1
    b.done(0)
    # with a known cost the first chunk is what fits, beyond `first`
    wide = WorkBudget(clock.t + 1.0, first=10, least=8, seconds_per_unit=1e-4, clock=clock)
    assert abs(wide.next_chunk(100_000) - 1.0 / (2 * SAFETY * 1e-4)) <= 1
    b.done(0)
    late = WorkBudget(clock.t - 1.0, first=1000, least=8, seconds_per_unit=1e-4, clock=clock)
    assert late.next_chunk(10_000) == 8  # past due: the least work, never none
