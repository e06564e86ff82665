"""``bench run --executor ray`` on a simulated multi-node cluster (``ray.cluster_utils.Cluster``:
a head without CPUs and two one-CPU worker nodes, each with its own worker directory): the
same results as the local pool, with one node removed while trials run."""

from __future__ import annotations

import os
import time

import pytest

ray = pytest.importorskip("ray")

from ray.cluster_utils import Cluster  # noqa: E402

from sparsedff.bench import grasp as G  # noqa: E402
from ray_helpers import TINY, rows, run_with_fault, same, trial_files, write_suite  # noqa: E402


@pytest.fixture
def cluster():
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0})
    # the local pool's OpenMP threads, for results equal to its (docs/cluster.md)
    threads = os.environ.get("OMP_NUM_THREADS") or str(os.cpu_count())
    nodes = [cluster.add_node(num_cpus=1, env_vars={"MUJOCO_GL": "egl", "OMP_NUM_THREADS": threads}) for _ in range(2)]
    ray.init(address=cluster.address, log_to_driver=False, configure_logging=False,
             runtime_env={"env_vars": {"MUJOCO_GL": "egl"}})
    cluster.wait_for_nodes()
    yield cluster, nodes
    ray.shutdown()
    cluster.shutdown()


@pytest.mark.slow
def test_a_run_survives_losing_a_node_with_the_same_results(cluster, tmp_path):
    cluster, nodes = cluster
    path = write_suite(tmp_path)
    local = G.main_run(tmp_path / "local", path, ["sparsedff", "dff"], workers=2, settings=TINY, quiet=True)
    out = tmp_path / "ray"

    def remove_a_node_after_the_first_trial() -> bool:
        if not list((out / "work" / "trials").rglob("dff.json")):
            return False
        cluster.remove_node(nodes[0], allow_graceful=False)
        return True

    results, removed = run_with_fault(out, path, remove_a_node_after_the_first_trial)
    assert removed, "no node was removed"
    deadline = time.time() + 60  # Ray's view of the cluster's CPUs catches up with the lost node in its own time
    while ray.cluster_resources().get("CPU", 0) != 1 and time.time() < deadline:
        time.sleep(0.5)
    assert ray.cluster_resources().get("CPU", 0) == 1, "one node is left"
    assert results["config"]["executor_cpus"] in (1, 2)  # the count the run saw at its end
    assert rows(results) == rows(local)
    same(trial_files(out), trial_files(tmp_path / "local"))
