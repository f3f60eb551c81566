"""Anytime decisions: the loop gives each decision a deadline, the controller sizes its
work to meet it.

A deadline is an instant on `time.perf_counter()`'s clock [s]. The loop sets it:

- serially, from the period, the longest scan and the check reserve:
  now + max(T − d_max − reserve, reserve);
- pipelined, the plan made during the scan that runs meanwhile: by the next frame less
  the reserve, frame + T − reserve (the scan itself lasts at most T − reserve); a fresh
  decision at the frame (the first, or after a plan missed) from the reserve:
  now + reserve;
- in `serve`, from the period.

`[controller] deadline` overrides it: a number of seconds from the start of each decision,
"auto" (the default: the loop's deadline when decisions are charged their measured wall
time, none when they are charged a fixed time, so seeded runs reproduce), or "off" (never:
the fixed budgets `max_candidates` and `batch` alone).

A controller does its work in chunks (`WorkBudget`): the first is small, the next ones as
large as the measured cost per unit allows before the deadline, capped by the fixed
budgets. Random candidates are independent, so any prefix of them is a fair sample and
stopping early still leaves the best plan found so far.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from tvflow.core import ValidationError, did_you_mean, finite_real, plain

DEADLINE_AUTO = "auto"
DEADLINE_OFF = "off"
DEADLINE_MISS_S = 0.010
"""A decision returned more than this past its deadline is a miss (`deadline_misses`)."""
SAFETY = 1.25
"""A chunk is sized for this many times its expected cost (noise, other processes)."""


def deadline_setting(value) -> float | str:
    """`[controller] deadline`: "auto", "off", or seconds > 0 (returned as a float)."""
    words = (DEADLINE_AUTO, DEADLINE_OFF)
    if isinstance(value, str):
        if value in words:
            return value
        raise ValidationError(
            f"ControllerParams.deadline must be seconds > 0, {DEADLINE_AUTO!r} or "
            f"{DEADLINE_OFF!r}, got {plain(value)}{did_you_mean(value, words)}"
        )
    unit = f"s (or {DEADLINE_AUTO!r}, {DEADLINE_OFF!r})"
    return finite_real("ControllerParams.deadline", value, lo=0, lo_open=True, unit=unit)


def serial_deadline(now: float, *, period: float, scan: float, reserve: float) -> float:
    """The deadline of a serial decision started at `now` [s]: the period less the longest
    scan and the reserve, but at least the reserve."""
    return now + max(period - scan - reserve, reserve)


def plan_deadline(step_start: float, *, period: float, reserve: float) -> float:
    """The deadline of the plan made during a step's scan (pipelined), the step having
    started at `step_start` (the frame): the next frame less the reserve. The scan runs
    meanwhile and lasts at most T − reserve, so a plan that meets this never makes the
    step overrun, however short the scan."""
    return step_start + max(period - reserve, 0.0)


def effective_deadline(setting, loop_deadline: float | None, *, start: float) -> float | None:
    """What a decision started at `start` must meet: the setting's seconds from `start`,
    the loop's deadline under "auto", or None ("off", or no loop deadline)."""
    if setting == DEADLINE_OFF:
        return None
    if setting == DEADLINE_AUTO or setting is None:
        return loop_deadline
    return start + float(setting)


class WorkBudget:
    """How many units of work (candidates, iterations) the next chunk may hold.

    Args:
        deadline: a `time.perf_counter()` instant, or None for no deadline (every chunk
            gets what it asks for).
        first: the size of the first chunk when there is no cost estimate yet.
        least: the fewest units of the first chunk, however late (a decision always
            looks at something).
        seconds_per_unit: a cost estimate carried over from earlier decisions, or None.
        clock: the clock (tests pass a fake one).
    """

    def __init__(
        self,
        deadline: float | None,
        *,
        first: int,
        least: int = 64,
        seconds_per_unit: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.deadline = deadline
        self.first = max(1, int(first))
        self.least = max(1, min(int(least), self.first))
        self.cost = seconds_per_unit
        self.clock = clock
        self.units = 0
        """Units done so far."""
        self.chunks = 0
        self._t0 = math.nan
        self._asked = 0

    @property
    def limited(self) -> bool:
        return self.deadline is not None

    def remaining(self) -> float:
        """Seconds left until the deadline (+inf without one)."""
        return math.inf if self.deadline is None else self.deadline - self.clock()

    def next_chunk(self, want: int, *, share: float = 1.0) -> int:
        """Units the next chunk may hold (<= want; 0 = stop now). The first chunk always
        runs (a decision evaluates something); later ones must fit before the deadline,
        in `share` of the time left (the rest is for work after the chunk)."""
        want = int(want)
        if want <= 0:
            return 0
        if self.deadline is None:
            n = want
        else:
            left = share * self.remaining()
            if self.chunks == 0:
                n = self.first  # no estimate yet: a small first chunk measures the cost
                if self.cost is not None and self.cost > 0:
                    # a carried estimate: half of what fits, so that the second chunk can
                    # still correct it (another process may have started meanwhile)
                    n = max(self.least, int(max(left, 0.0) / (2 * SAFETY * self.cost)))
            elif self.cost is None or left <= 0:
                n = 0
            else:
                n = int(left / (SAFETY * self.cost))
            n = min(want, n)
        self._asked = n
        self._t0 = self.clock()
        return n

    def done(self, units: int) -> None:
        """The chunk just run held `units`: update the cost estimate from its wall time."""
        seconds = self.clock() - self._t0
        self._t0 = math.nan
        self.chunks += 1
        self.units += int(units)
        if units > 0 and seconds > 0:
            c = seconds / units
            # The largest recent cost wins quickly, a lower one slowly (a busy machine).
            self.cost = c if self.cost is None or c > self.cost else 0.5 * (self.cost + c)

    def settle(self, total: int) -> None:
        """The decision ended with `total` units done: close a chunk its search left
        open (random search stops inside a chunk), so its cost counts."""
        if math.isfinite(self._t0) and self.units < total:
            self.done(total - self.units)
        self._t0 = math.nan

    def missed(self) -> bool:
        """Whether now is more than `DEADLINE_MISS_S` past the deadline."""
        return self.deadline is not None and self.clock() - self.deadline > DEADLINE_MISS_S


def accepts_deadline(propose) -> bool:
    """Whether a controller's `propose` takes ``deadline=`` (older plug-ins do not: they
    are called without one and do their fixed work)."""
    import inspect

    try:
        params = inspect.signature(propose).parameters
    except (TypeError, ValueError):
        return False
    return "deadline" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def loop_deadline(controller, now: float, *, period: float, reserve: float, pipelined: bool):
    """The loop's deadline for a decision at the frame, `now` [s, perf_counter]:
    serially the period [s] less the controller's longest scan and the `reserve` [s];
    pipelined the reserve (the plan made during the last scan is only checked; a fresh
    decision must fit)."""
    if pipelined:
        return now + reserve
    schedule = getattr(controller, "schedule", None) or [(period, 0)]
    scan = max(float(d) for d, _ in schedule)
    return serial_deadline(now, period=period, scan=scan, reserve=reserve)


def missed_deadline(controller, deadline: float | None, *, start: float) -> bool:
    """Whether the decision begun at `start` [s, perf_counter] returned more than
    `DEADLINE_MISS_S` past its effective deadline (the controller's `[controller]
    deadline` setting over the loop's `deadline`)."""
    setting = getattr(getattr(controller, "params", None), "deadline", DEADLINE_AUTO)
    effective = effective_deadline(setting, deadline, start=start)
    return effective is not None and time.perf_counter() - effective > DEADLINE_MISS_S


class DeadlineProposer:
    """Calls a controller's `propose` with ``deadline=`` where it takes one
    (`accepts_deadline`, asked once, at the first call), else without."""

    def __init__(self) -> None:
        self._takes: bool | None = None

    def propose(self, controller, positions, targets, *, assignment, deadline: float | None):
        """``controller.propose(positions, targets, assignment=..., [deadline=...])``."""
        propose = controller.propose
        if self._takes is None:
            self._takes = accepts_deadline(propose)
        if self._takes:
            return propose(positions, targets, assignment=assignment, deadline=deadline)
        return propose(positions, targets, assignment=assignment)
