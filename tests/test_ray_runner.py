"""The ray runner: the same curves as the serial and process runners, failures reported, two nodes.

Skipped without the optional ``ray`` extra. A local Ray instance is started once for the module;
the two-node test starts its own cluster on loopback (``ray.cluster_utils.Cluster``, whose
``shutdown`` ends only its own processes: ``ray stop`` would end every Ray process by name).
"""

import os
import signal
from dataclasses import dataclass

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from mbpg import zoo  # noqa: E402
from mbpg.experiment import JobFailure, JobsFailed, compare, run_jobs  # noqa: E402

pytestmark = pytest.mark.ray
ENV = "mbpg/LinearQuadratic-v0"


@dataclass(frozen=True)
class Spec:
    entry: str
    seed: int


def die_or_square(spec):
    """A job that dies outright (SIGKILL: no exception to catch) on seed 2, raises on seed 3."""
    if spec.seed == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    if spec.seed == 3:
        raise KeyError("no square for three")
    return spec.seed**2


def failing(env, seed):
    if seed == 1:
        raise RuntimeError(f"boom on seed {seed}")
    return zoo.gpomdp(env, seed)


def run(runner, entries=None, seeds=(0, 1), **kw):
    return compare(
        entries or {"gpomdp": zoo.gpomdp},
        ENV,
        seeds=seeds,
        budget=1500,
        eval_every=500,
        eval_episodes=4,
        runner=runner,
        progress=False,
        **kw,
    )


def same(a, b):
    return all(
        np.array_equal(getattr(a, c), getattr(b, c))
        for c in ("steps", "episodes", "return_mean", "return_std")
    )


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, logging_level="WARNING")
    yield
    ray.shutdown()


def test_ray_runner_gives_the_serial_curves_and_reports_failures(local_ray):
    serial = run("serial", checkpoint_every=2)
    on_ray = run("ray", checkpoint_every=2)
    for seed in (0, 1):
        assert same(serial.curves["gpomdp"][seed], on_ray.curves["gpomdp"][seed])
    assert not same(serial.curves["gpomdp"][0], serial.curves["gpomdp"][1])
    node = ray.get_runtime_context().get_node_id()
    assert {info["node"] for info in on_ray.jobs["gpomdp"].values()} == {node}
    out = run_jobs(die_or_square, [Spec("sq", s) for s in (0, 1, 3, 4)], runner="ray", progress=False)
    assert out[0] == 0 and out[1] == 1 and out[3] == 16
    assert isinstance(out[2], JobFailure) and (out[2].entry, out[2].seed, out[2].error_type) == (
        "sq",
        3,
        "KeyError",
    )


@pytest.mark.slow
def test_ray_reports_killed_workers_and_failing_factories_and_keeps_the_rest(local_ray):
    out = run_jobs(die_or_square, [Spec("sq", s) for s in range(5)], runner="ray", progress=False)
    assert out[0] == 0 and out[1] == 1 and out[4] == 16
    assert isinstance(out[3], JobFailure) and (out[3].entry, out[3].seed, out[3].error_type) == (
        "sq",
        3,
        "KeyError",
    )
    assert isinstance(out[2], JobFailure) and (out[2].entry, out[2].seed) == ("sq", 2)
    assert "Worker" in out[2].error_type or "Died" in out[2].error_type, out[2].error_type
    with pytest.raises(JobsFailed) as info:
        run("ray", entries={"bad": failing})
    f = info.value.failures[0]
    assert (f.entry, f.seed, f.error_type) == ("bad", 1, "RuntimeError") and "boom" in f.message
    assert set(info.value.comparison.curves["bad"]) == {0}


@pytest.mark.slow
def test_serial_process_and_ray_runners_give_identical_curves(local_ray):
    entries = {"gpomdp": zoo.gpomdp, "lqr": zoo.lqr_optimal}
    serial = run("serial", entries)
    process = run("process", entries, workers=2)
    on_ray = run("ray", entries)
    for entry in entries:
        for seed in (0, 1):
            assert same(serial.curves[entry][seed], process.curves[entry][seed])
            assert same(serial.curves[entry][seed], on_ray.curves[entry][seed])


@pytest.mark.slow
def test_a_two_node_loopback_cluster_runs_jobs_on_both_nodes(tmp_path):
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()  # the module's local instance: this test drives its own cluster
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        serial = run("serial", seeds=(0, 1, 2, 3))
        on_cluster = run("ray", seeds=(0, 1, 2, 3), ray_address=cluster.address, out_dir=tmp_path)
        assert not ray.is_initialized()  # run_jobs connected, and disconnected after
        nodes = {info["node"] for info in on_cluster.jobs["gpomdp"].values()}
        ids = {n.node_id for n in [cluster.head_node, *cluster.worker_nodes]}
        assert nodes == ids and len(ids) == 2
        for seed in (0, 1, 2, 3):
            assert same(serial.curves["gpomdp"][seed], on_cluster.curves["gpomdp"][seed])
        assert len(list((tmp_path / "jobs").iterdir())) == 4
        # A rerun with resume reads every job back, on no node.
        again = run("ray", seeds=(0, 1, 2, 3), ray_address=cluster.address, out_dir=tmp_path, resume=True)
        assert all(info["from_file"] for info in again.jobs["gpomdp"].values())
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()
