"""Nothing waits for a build (issue 18, item 2): a new model's step maps are built in the
background, the controller decides on the maps it has until they are ready.

The builders here are fakes that block on an event, so that the tests say which model
each decision used without any timing."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
from tvflow.engine import MapBuilds, Runner, loop_setup, parse_scenario, simulated_sample
from tvflow.engine._map_builds import maps_ready, scan_counts


class GatedBuilder:
    """A fake builder whose background build waits for `gate`; records what it built.
    `ready` says whether a model needs no build (never, by default)."""

    def __init__(self, *, ready: bool = False, fail: str | None = None) -> None:
        self.gate = threading.Event()
        self.built: list = []
        self.here: list = []
        self.loaded: list = []
        self.started = threading.Event()
        self._ready = ready
        self._fail = fail

    def ready(self, model, counts) -> bool:
        return self._ready

    def accepts(self, model) -> bool:
        return True

    def build(self, model, counts) -> None:
        self.started.set()
        assert self.gate.wait(30), "the test never opened the gate"
        if self._fail:
            raise RuntimeError(self._fail)
        self.built.append(model)

    def load(self, model, counts) -> bool:
        self.loaded.append(model)
        return True

    def build_here(self, model, counts) -> None:
        self.here.append((model, counts))


def _model(v: float):
    return SimpleNamespace(mode="map", params=SimpleNamespace(velocity_factor=v))


def test_decisions_keep_the_old_model_until_the_build_is_done():
    old, new = _model(4.0), _model(5.0)
    ctl = SimpleNamespace(model=old, schedule=[(0.5, 1000), (0.25, 500)])
    fake = GatedBuilder()
    builds = MapBuilds(ctl, builder=fake)
    builds.request(new)
    assert fake.started.wait(30)
    for _ in range(3):  # decisions meanwhile: the old model, and nothing hangs
        assert not builds.poll()
        assert ctl.model is old
    assert builds.target is new and builds.building
    fake.gate.set()
    assert builds.wait(30)
    assert ctl.model is new and builds.switches == 1 and fake.built == [new]
    assert fake.loaded == [new]  # its maps loaded on this thread, at the hand-over
    assert builds.target is new  # the controller's own now


def test_the_newest_request_wins():
    ctl = SimpleNamespace(model=_model(4.0), schedule=[(0.5, 1000)])
    fake = GatedBuilder()
    builds = MapBuilds(ctl, builder=fake)
    first, second, third = _model(4.5), _model(5.0), _model(5.5)
    builds.request(first)
    assert fake.started.wait(30)
    builds.request(second)
    builds.request(third)  # replaces `second` in the queue
    assert builds.target is third
    fake.gate.set()
    assert builds.wait(30)
    assert fake.built == [first, third]
    assert ctl.model is third


def test_a_model_that_needs_no_build_and_a_synchronous_request_switch_at_once():
    ctl = SimpleNamespace(model=_model(4.0), schedule=[(0.5, 1000)])
    fake = GatedBuilder(ready=True)
    ready = _model(4.4)
    MapBuilds(ctl, builder=fake).request(ready)
    assert ctl.model is ready and fake.here == [] and not fake.started.is_set()
    fake = GatedBuilder()
    sync = _model(4.8)
    MapBuilds(ctl, builder=fake).request(sync, background=False)  # a fixed decision time
    assert ctl.model is sync and fake.here == [(sync, (1000,))]


def test_a_failed_build_keeps_the_model_and_says_why():
    old = _model(4.0)
    ctl = SimpleNamespace(model=old, schedule=[(0.5, 1000)])
    fake = GatedBuilder(fail="out of memory")
    fake.gate.set()
    builds = MapBuilds(ctl, builder=fake)
    builds.request(_model(6.0))
    assert builds.wait(30)
    assert ctl.model is old and builds.target is old
    assert builds.errors == ["RuntimeError: out of memory"]


def test_scan_counts_and_nothing_to_build_outside_map_mode():
    from tvflow.engine import flow_model
    from tvflow.kernels import FlowParams

    table = flow_model(FlowParams(), mode="table")
    ctl = SimpleNamespace(model=table, schedule=[(0.5, 1000), (0.25, 500), (1.0, 1000)])
    assert scan_counts(ctl) == (500, 1000)
    assert scan_counts(SimpleNamespace(model=table, period=0.5)) == (1000,)
    assert maps_ready(table, (1000,))


def test_the_worker_process_builds_maps_the_loop_then_loads():
    """The real builder: a worker process writes the maps to the disk cache; the hand-
    over loads them (no build on this thread), and they are the maps this process would
    have built (same look-ups)."""
    from tvflow.engine import flow_model
    from tvflow.kernels import FlowParams

    base = flow_model(FlowParams(velocity_factor=3.1), mode="map")
    ctl = SimpleNamespace(model=base, schedule=[(0.05, 100)])
    builds = MapBuilds(ctl)
    builds.prebuild()
    assert maps_ready(base, (100,))
    new = base.with_velocity_factor(3.4)
    assert not maps_ready(new, (100,))
    builds.request(new)
    assert ctl.model is base  # not yet: built in the worker
    assert builds.wait(300) and builds.errors == []
    assert ctl.model is new and maps_ready(new, (100,)) and builds.builds == 1
    pts = np.array([[1.0, 2.0], [-5.0, 3.0]])
    paths = np.array([[0.0, 0.0, 0.3]])
    here = flow_model(FlowParams(velocity_factor=3.4), mode="table")
    np.testing.assert_allclose(
        new.trajectories(pts, paths, scan_count=100),
        here.trajectories(pts, paths, scan_count=100),
        atol=2e-3,
    )


CLOSED = """
seed = 5
[flow]
velocity_factor = 4.0
[step]
duration = 0.5
[model]
mode = "table"
calibrate = "online"
[controller]
method = "best-of-batch"
max_candidates = 256
batch = 256
[particles]
grid = { rows = 2, cols = 2, spacing = 12.0, centre = [0.0, 0.0] }
[targets]
grid = { rows = 2, cols = 2, spacing = 10.0, centre = [0.0, 0.0] }
[run]
max_steps = 8
stop_rms = 0.0
max_stalled_steps = 0
true_velocity_factor = 7.0
pipeline = true
decision_time = "measured"
"""


def test_online_calibration_in_real_time_builds_in_the_background():
    """A loop charged real time: the calibration's new model waits for its (fake, slow)
    build; the decisions meanwhile use the old one; after it, the new one."""
    sc = parse_scenario(CLOSED, source="closed.toml")
    setup = loop_setup(sc)
    fake = GatedBuilder()
    cal = setup.calibration
    cal.builds = MapBuilds(setup.controller, builder=fake)
    used: list[float] = []
    opened_at = 4

    def on_step(record) -> None:
        used.append(setup.controller.model.params.velocity_factor)
        if record.step == opened_at - 1:
            fake.gate.set()
            assert cal.builds.wait(30)  # the build is done before the next frame

    runner = Runner(
        simulated_sample(sc, setup),
        setup.controller,
        setup.targets,
        params=sc.run,
        on_step=on_step,
        calibration=cal,
        pipeline=setup.pipeline,
    )
    r = runner.run()
    assert r.steps == 8  # every decision returned while the build was held up
    assert cal.rebuilds >= 1 and fake.built
    assert used[:opened_at] == [4.0] * opened_at  # the maps it had
    switched = fake.built[-1].params.velocity_factor
    assert switched != 4.0 and used[opened_at] != 4.0
    assert cal.builds.switches >= 1
    estimates = [rec.velocity_factor for rec in r.records]
    assert estimates[1] != 4.0  # the estimate itself moved at once


def test_with_a_fixed_decision_time_the_switch_is_immediate_and_reproducible():
    text = CLOSED.replace('decision_time = "measured"', "decision_time = 0.0")
    sc = parse_scenario(text, source="closed.toml")
    runs = []
    for _ in range(2):
        setup = loop_setup(sc)
        used: list[float] = []
        Runner(
            simulated_sample(sc, setup),
            setup.controller,
            setup.targets,
            params=sc.run,
            on_step=lambda rec, s=setup, u=used: u.append(
                s.controller.model.params.velocity_factor
            ),
            calibration=setup.calibration,
        ).run()
        runs.append(used)

    assert runs[0] == runs[1]
    assert runs[0][0] == 4.0 and runs[0][1] != 4.0  # switched before the second decision


def test_prebuild_leaves_nothing_to_build():
    from tvflow.engine import flow_model
    from tvflow.kernels import FlowParams

    model = flow_model(FlowParams(velocity_factor=3.3), mode="map")
    ctl = SimpleNamespace(model=model, schedule=[(0.05, 100), (0.1, 200)])
    assert not maps_ready(model, (100, 200))
    MapBuilds(ctl).prebuild()
    assert maps_ready(model, (100, 200))


def test_warm_up_leaves_the_controllers_random_stream_as_it_was():
    """A warmed controller decides exactly as an unwarmed twin of the same seed."""
    from tvflow.engine import ControllerParams, ObjectiveParams, flow_model, make_controller
    from tvflow.kernels import FlowParams

    model = flow_model(FlowParams(velocity_factor=9.0), mode="map")

    def ctl():
        params = ControllerParams(method="mpc", max_candidates=256)
        return make_controller(params, model=model, objective=ObjectiveParams(), period=0.25, rng=7)

    k = (np.arange(2) - 0.5) * 10.0
    targets = np.stack(np.meshgrid(k, k), axis=-1).reshape(-1, 2)
    start = targets + 2.0
    warmed, twin = ctl(), ctl()
    MapBuilds(warmed).warm_up(targets)
    assert maps_ready(model, scan_counts(warmed))
    assert warmed.work.cost is None  # the compilation's cost is forgotten
    a, b = warmed.propose(start, targets), twin.propose(start, targets)
    np.testing.assert_array_equal(a.path, b.path)
    np.testing.assert_array_equal(a.predicted_positions, b.predicted_positions)
