"""The decide phase of a `Runner` step: the controller's decision, or the pipeline's
(the plan made during the last scan, checked on the new frame), and the next plan made
while the plant scans; deadline misses are counted in the run's tally."""

from __future__ import annotations

import time
from collections.abc import Callable

from tvflow.core import Observation

from ._deadline import DeadlineProposer, missed_deadline, plan_deadline
from ._loop_state import RunTally, StepSetting


def count_late(controller, tally: RunTally, deadline: float | None, start: float) -> None:
    """Count a deadline miss of the decision begun at `start` (`missed_deadline`)."""
    if missed_deadline(controller, deadline, start=start):
        tally.deadline_misses += 1


def decide(
    controller,
    pipeline,
    proposer: DeadlineProposer,
    tally: RunTally,
    obs: Observation,
    s: StepSetting,
):
    """(decision, decision_ms, full): the pipeline's (checked plan or a fresh one) or the
    controller's (through `proposer`: ``deadline=`` where it takes it); `full` when it
    was decided afresh (a deadline miss counts then). The work done joins the tally."""
    if pipeline is not None:
        redecided, had_plan = pipeline.redecisions, pipeline.plan is not None
        decision, serial = pipeline.decide(
            obs.positions, s.targets, assignment=s.assignment, deadline=s.deadline
        )
        full = (not had_plan) or pipeline.redecisions > redecided
        decision_ms = 1e3 * serial
        tally.work.append(pipeline.work)
    else:
        decision = proposer.propose(
            controller, obs.positions, s.targets, assignment=s.assignment, deadline=s.deadline
        )
        measured_ms = 1e3 * (time.perf_counter() - s.wall0)
        decision_ms = float(getattr(decision, "decision_ms", None) or measured_ms)
        tally.work.append(int(getattr(decision, "candidates_evaluated", 0) or 0))
        full = True
    if full:
        count_late(controller, tally, s.deadline, s.wall0)
    return decision, decision_ms, full


def planner(
    controller, pipeline, tally: RunTally, s: StepSetting, decision
) -> tuple[Callable[[], float] | None, list[bool]]:
    """(during, planned): what the plant calls while it scans `decision` (`Plant.act`'s
    ``during=``): the pipeline plans the next step, by the plan deadline where decisions
    are measured, and returns the plan's charged time [s]; `planned[0]` turns True once
    it ran. (None, [False]) without a pipeline."""
    planned = [False]
    if pipeline is None:
        return None, planned

    def during() -> float:
        planned[0] = True
        t = time.perf_counter()
        dl: float | None = None
        if s.measured:
            reserve = pipeline.params.reserve_for(s.period)
            dl = plan_deadline(s.wall0, period=s.period, reserve=reserve)
        seconds = pipeline.plan_next(decision, s.targets, assignment=s.assignment, deadline=dl)
        count_late(controller, tally, dl, t)
        return seconds if s.measured else s.fixed

    return during, planned
