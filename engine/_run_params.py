"""When a `Runner` run stops, and what it records: `RunParams` (a scenario's `[run]`)."""

from __future__ import annotations

from dataclasses import dataclass

from tvflow.core import count, finite_real, flag

MEASURED = "measured"
"""`RunParams.decision_time` value: charge each decision's measured wall time, as in the lab."""


@dataclass(frozen=True)
class RunParams:
    """When a run stops, and what it records.

    Attributes:
        max_steps: the most steps taken.
        stop_rms: [µm] stop as soon as the observed RMS distance is below this.
        max_stalled_steps: stop after this many consecutive stalled steps; 0 = never.
        decision_time: [s] how long the plant waits for each decision (laser off, particles
            diffusing): a fixed number keeps seeded runs exactly reproducible;
            "measured" uses each decision's wall time, as in the lab.
        record_every: if set (scans), each record holds the model's predicted trajectory
            of the chosen path, a frame every `record_every` scans.
        timeout: [s] wall-clock limit of the whole run; None = none.
        max_glitches: consecutive recoverable glitches (dropped frames) that end the run
            with the glitch's error.
        pipeline: decide step k+1 while step k's scan runs (see `DecisionPipeline`);
            None = where it helps: whenever the decision time is "measured".
        latency: [s] the age of a frame's positions when they reach the controller
            (exposure/2 + readout + detection), where the plant does not stamp them
            (`Observation.positions_time`); the `Runner` predicts them forward through
            the scans run since (`tvflow.engine` latency compensation), and the
            simulated sample shows positions this old.
    """

    max_steps: int = 200
    stop_rms: float = 0.5
    max_stalled_steps: int = 20
    decision_time: float | str = 0.0
    record_every: int | None = None
    timeout: float | None = None
    max_glitches: int = 5
    pipeline: bool | None = None
    latency: float = 0.0

    @property
    def pipelined(self) -> bool:
        """`pipeline`, or where None ("where it helps"): decision_time == "measured"."""
        if self.pipeline is not None:
            return bool(self.pipeline)
        return self.decision_time == MEASURED

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name, lo in (("max_steps", 0), ("max_stalled_steps", 0), ("max_glitches", 1)):
            set_(self, name, count(f"RunParams.{name}", getattr(self, name), lo=lo))
        set_(self, "stop_rms", finite_real("RunParams.stop_rms", self.stop_rms, lo=0, unit="µm"))
        set_(self, "latency", finite_real("RunParams.latency", self.latency, lo=0, unit="s"))
        if self.decision_time != MEASURED:
            v = finite_real(
                "RunParams.decision_time", self.decision_time, lo=0, unit=f"s (or {MEASURED!r})"
            )
            set_(self, "decision_time", v)
        if self.record_every is not None:
            set_(self, "record_every", count("RunParams.record_every", self.record_every, lo=1))
        if self.timeout is not None:
            v = finite_real("RunParams.timeout", self.timeout, lo=0, lo_open=True, unit="s")
            set_(self, "timeout", v)
        if self.pipeline is not None:  # None: where it helps
            set_(self, "pipeline", flag("RunParams.pipeline", self.pipeline))
