"""A sweep on a two-node Ray cluster on one machine (`ray.cluster_utils.Cluster`).

Each node has one CPU, so the two workers must run on different nodes; the rows are
still the same as the runs made directly.
"""

from __future__ import annotations

import logging

import pytest

ray = pytest.importorskip("ray", reason="the sweep extra (ray[tune]) is not installed")

from sweep_scenarios import TINY  # noqa: E402
from tvflow.engine import load_scenario, simulate_scenario  # noqa: E402
from tvflow.studies import WALL_CLOCK_FIELDS, load_sweep, run_sweep  # noqa: E402


def test_sweep_runs_on_both_nodes(tmp_path):
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        ray.init(address=cluster.address, log_to_driver=False, logging_level=logging.WARNING)
        cluster.wait_for_nodes()
        node_ids = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
        assert len(node_ids) == 2

        (tmp_path / "tiny.toml").write_text(TINY)
        sweep = tmp_path / "sweep.toml"
        sweep.write_text('scenario = "tiny.toml"\nseeds = 4\n')
        result = run_sweep(load_sweep(sweep))
        assert result.workers == 2 and not result.interrupted
        assert {i.node_id for i in result.info} == node_ids  # both nodes ran runs
        scenario = load_scenario(tmp_path / "tiny.toml")
        for row in result.rows:
            ref = simulate_scenario(scenario, seed=row["seed"]).to_dict()
            got = {k: v for k, v in row["summary"].items() if k not in WALL_CLOCK_FIELDS}
            assert got == {k: v for k, v in ref.items() if k not in WALL_CLOCK_FIELDS}
    finally:
        ray.shutdown()
        cluster.shutdown()
