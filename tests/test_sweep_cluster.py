"""`earl sweep --address` on Ray's multi-node test cluster on this machine (a head without CPUs and two
worker nodes, every node on 127.0.0.1): both workers compute chunks, and the rows are those one node gives."""

import json

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from rig.experiment import sweep as sweep_cli, sweep_run
from rig.experiment.sweep_config import parse_sweep

# one local Ray at a time on this machine: the Ray tests share one pytest-xdist worker (--dist loadgroup)
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]

SETTINGS = """
[non-social]
[a]
magnitude = 2.0
window = [2, 3]
"""
NODE = {"num_cpus": 1, "object_store_memory": 80 * 2**20, "node_ip_address": "127.0.0.1"}
ORDER = [("setting", "ascending"), ("run", "ascending"), ("trial", "ascending")]


@pytest.fixture(scope="module")
def cluster():
    sweep_run.ray_env()
    import ray
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={**NODE, "num_cpus": 0, "include_dashboard": False})
    nodes = [cluster.add_node(**NODE) for _ in range(2)]
    cluster.wait_for_nodes()
    yield cluster, nodes
    ray.shutdown()
    cluster.shutdown()


def test_two_worker_nodes_give_the_rows_of_one(cluster, tmp_path):
    cluster, _ = cluster
    settings = tmp_path / "settings.toml"
    settings.write_text(SETTINGS)
    sweep = parse_sweep(
        {
            "seed": 3,
            "blocks": 1,
            "pairs": 2,
            "trials": 5,
            "cap": 800,
            "chunk_runs": 1,
            "settings": str(settings),
            "grid": {"arms": ["a"]},
        }
    )
    out = tmp_path / "out"
    sweep_cli.prepare(out, sweep, "test")
    assert sweep_cli.run(out, sweep, address=cluster.address, progress=False) == 0
    chunks = sweep.chunks()
    manifests = [json.loads(sweep_run.manifest_file(out, c).read_text()) for c in chunks]
    assert all(m["node_id"] for m in manifests)
    assert len({m["node_id"] for m in manifests}) == 2  # both worker nodes ran chunks (the head has no CPU)
    # One node: the same chunks computed here, in this process, outside Ray.
    for chunk in chunks:
        alone = sweep_run.run_chunk(sweep, chunk)["columns"]
        got = pq.read_table(sweep_run.chunk_file(out, chunk)).drop_columns(["block"])
        assert got.sort_by(ORDER).equals(
            pa.table({f.name: pa.array(alone[f.name], f.type) for f in got.schema}).sort_by(ORDER)
        )
    assert (out / "summary.md").exists()
