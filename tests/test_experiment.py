"""compare(): identical curves from both runners, planners as flat lines, failures kept, files written."""

import functools
import json
import os

import numpy as np
import pytest

import mbpg
from mbpg import zoo
from mbpg.experiment import Comparison, JobFailure, JobsFailed, compare, run_jobs
from mbpg.learners import GPOMDP, LikelihoodRatioConfig
from mbpg.policies import LinearGaussianPolicy

ENV = "mbpg/LinearQuadratic-v0"


def small_gpomdp(env, seed):
    cfg = LikelihoodRatioConfig(
        learning_rate=0.05, optimizer="adam", batch_episodes=8, discount=0.95, seed=seed
    )
    return GPOMDP(LinearGaussianPolicy(env.observation_space, env.action_space), cfg)


def failing(env, seed, *, fail_seed):
    if seed == fail_seed:
        raise RuntimeError(f"boom on seed {seed}")
    return small_gpomdp(env, seed)


def run(runner, **kw):
    return compare(
        {"gpomdp": small_gpomdp, "lqr": zoo.lqr_optimal},
        ENV,
        seeds=(0, 1),
        budget=1200,
        eval_every=400,
        eval_episodes=4,
        runner=runner,
        progress=False,
        **kw,
    )


def same_results(a, b):
    return all(
        np.array_equal(getattr(a, c), getattr(b, c))
        for c in ("steps", "episodes", "return_mean", "return_std")
    )


def test_same_seed_identical_curves_from_serial_and_process_runners():
    serial = run("serial")
    again = run("serial")
    process = run("process", workers=2)
    for entry in ("gpomdp", "lqr"):
        for seed in (0, 1):
            assert same_results(serial.curves[entry][seed], again.curves[entry][seed])
            assert same_results(serial.curves[entry][seed], process.curves[entry][seed])
    # Different seeds differ (the test could not pass by ignoring seeds).
    assert not same_results(serial.curves["gpomdp"][0], serial.curves["gpomdp"][1])


def test_curves_have_evaluation_points_and_planners_are_flat(tmp_path):
    comp = run("serial", out_dir=tmp_path)
    c = comp.curves["gpomdp"][0]
    assert c.steps[0] == 0 and c.steps[-1] >= 1200
    assert len(c) >= 4  # start, every 400 steps, end
    assert np.all(np.diff(c.steps) > 0) and np.all(np.diff(c.wall_time) >= 0)
    flat = comp.curves["lqr"][0]
    np.testing.assert_array_equal(flat.steps, [0, 1200])
    assert flat.return_mean[0] == flat.return_mean[1]
    # The learner starts at gain 0 and ends closer to the optimum than it began.
    assert c.return_mean[-1] > c.return_mean[0]
    # Files: CSV (readable back), JSON summary, PNG.
    assert (tmp_path / "curves.png").stat().st_size > 1000
    back = Comparison.load_csv(tmp_path / "curves.csv")
    assert same_results(back.curves["gpomdp"][1], comp.curves["gpomdp"][1])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [e["entry"] for e in summary["entries"]] == ["gpomdp", "lqr"]


def test_a_failing_job_is_reported_and_the_others_are_kept(tmp_path):
    with pytest.raises(JobsFailed) as info:
        compare(
            {"ok": small_gpomdp, "bad": functools.partial(failing, fail_seed=1)},
            ENV,
            seeds=(0, 1),
            budget=400,
            eval_episodes=2,
            progress=False,
            out_dir=tmp_path,
            runner="serial",
        )
    err = info.value
    assert len(err.failures) == 1
    f = err.failures[0]
    assert (f.entry, f.seed, f.error_type) == ("bad", 1, "RuntimeError") and "boom" in f.message
    assert set(err.comparison.curves["ok"]) == {0, 1} and set(err.comparison.curves["bad"]) == {0}
    assert (tmp_path / "curves.csv").exists()


def test_bad_arguments_raise_naming_them():
    with pytest.raises(ValueError, match="runner"):
        compare({"a": small_gpomdp}, ENV, budget=10, runner="cluster")
    with pytest.raises(ValueError, match="budget"):
        compare({"a": small_gpomdp}, ENV, budget=0)
    with pytest.raises(ValueError, match="seeds"):
        compare({"a": small_gpomdp}, ENV, budget=10, seeds=(1, 1))
    with pytest.raises(ValueError, match="entries"):
        compare({}, ENV, budget=10)
    with pytest.raises(TypeError, match="picklable"):
        compare({"a": lambda env, seed: small_gpomdp(env, seed)}, ENV, budget=10, runner="process")
    with pytest.raises(ValueError, match="entry: expected one of"):
        zoo.get("no-such-learner")


def test_public_api_is_reachable_from_the_package():
    for name in (
        "Policy",
        "StochasticPolicy",
        "DeterministicPolicy",
        "DynamicsModel",
        "Learner",
        "Planner",
        "Curve",
        "TrainResult",
        "PlanResult",
        "collect",
        "evaluate",
        "compare",
    ):
        assert hasattr(mbpg, name), name


class CrashingGPOMDP(GPOMDP):
    """GPOMDP that dies once at iteration 5 (the stand-in for a killed job), unless ``marker`` exists."""

    marker: str | None = None
    first_iterations: list[int] = []

    def update(self, batch):
        if not hasattr(self, "_seen"):
            self._seen = True
            CrashingGPOMDP.first_iterations.append(self.iteration)
        if self.iteration == 5 and self.marker is not None and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            raise RuntimeError("killed at iteration 5")
        return super().update(batch)


def crashing_gpomdp(env, seed, *, marker=None, crash_seed=1):
    learner = small_gpomdp(env, seed)
    if seed == crash_seed:
        learner.__class__ = CrashingGPOMDP
        learner.marker = marker
    return learner


def resumable(out_dir=None, entry=small_gpomdp, **kw):
    return compare(
        {"gpomdp": entry},
        ENV,
        seeds=(0, 1),
        budget=4000,
        eval_every=800,
        eval_episodes=4,
        runner="serial",
        progress=False,
        checkpoint_every=2,
        out_dir=out_dir,
        **kw,
    )


def test_an_interrupted_comparison_resumes_to_the_uninterrupted_curves(tmp_path):
    reference = resumable()  # the same checkpoint cadence, no files: the definition of the run
    marker = str(tmp_path / "crashed")
    entry = functools.partial(crashing_gpomdp, marker=marker)
    with pytest.raises(JobsFailed) as info:
        resumable(tmp_path / "run", entry=entry)
    assert [(f.entry, f.seed, f.error_type) for f in info.value.failures] == [("gpomdp", 1, "RuntimeError")]
    jobs = tmp_path / "run" / "jobs"
    assert sorted(p.name for p in jobs.iterdir()) == ["gpomdp__seed0.json"]
    assert (tmp_path / "run" / "checkpoints" / "gpomdp__seed1" / "latest.pt").is_file()
    saved = json.loads((jobs / "gpomdp__seed0.json").read_text())
    assert saved["key"]["seed"] == 0 and saved["curve"]["steps"][0] == 0
    CrashingGPOMDP.first_iterations.clear()
    again = resumable(tmp_path / "run", entry=entry, resume=True)
    assert CrashingGPOMDP.first_iterations == [4]  # continued from the checkpoint after iteration 4
    assert again.jobs["gpomdp"][0]["from_file"] and not again.jobs["gpomdp"][1]["from_file"]
    for seed in (0, 1):
        assert same_results(again.curves["gpomdp"][seed], reference.curves["gpomdp"][seed])
        # Wall time runs on across the interruption (the resumed job's clock starts where it was).
        assert np.all(np.diff(again.curves["gpomdp"][seed].wall_time) >= 0)
    assert (jobs / "gpomdp__seed1.json").is_file()
    # A finished comparison resumed again reads every job back.
    last = resumable(tmp_path / "run", entry=entry, resume=True)
    assert all(info["from_file"] for info in last.jobs["gpomdp"].values())
    # Results of another comparison in the same folder are refused, naming the file and field.
    with pytest.raises(ValueError, match=r"gpomdp__seed0\.json.*budget"):
        compare(
            {"gpomdp": entry},
            ENV,
            seeds=(0,),
            budget=800,
            runner="serial",
            progress=False,
            checkpoint_every=2,
            out_dir=tmp_path / "run",
            resume=True,
            eval_every=800,
            eval_episodes=4,
        )
    with pytest.raises(ValueError, match="resume=True needs the out_dir"):
        resumable(resume=True)


def _job_square(spec):
    if spec.seed == 3:
        raise KeyError("no square for three")
    return spec.seed**2


def test_run_jobs_runs_any_job_function_and_reports_failures():
    from types import SimpleNamespace

    specs = [SimpleNamespace(entry="sq", seed=s) for s in range(5)]
    out = run_jobs(_job_square, specs, runner="serial", progress=False)
    assert out[:3] == [0, 1, 4] and out[4] == 16
    assert isinstance(out[3], JobFailure) and (out[3].entry, out[3].seed, out[3].error_type) == (
        "sq",
        3,
        "KeyError",
    )
    with pytest.raises(ValueError, match="runner"):
        run_jobs(_job_square, specs, runner="cluster")
    with pytest.raises(ValueError, match="ray_address"):
        run_jobs(_job_square, specs, runner="serial", ray_address="127.0.0.1:1")
    with pytest.raises(TypeError, match="job_fn"):
        run_jobs(lambda s: s, specs, runner="process")


def test_the_process_runner_refuses_an_unguarded_script_in_one_line(tmp_path):
    # A spawned worker re-imports the script: an unguarded call would run again in every worker.
    import subprocess
    import sys

    call = "from mbpg.experiment import check_main_guard\n"
    (tmp_path / "unguarded.py").write_text(call + "check_main_guard()\nprint('started')\n")
    (tmp_path / "guarded.py").write_text(
        call + "if __name__ == '__main__':\n    check_main_guard()\n    print('started')\n"
    )
    bad = subprocess.run([sys.executable, "unguarded.py"], cwd=tmp_path, capture_output=True, text=True)
    assert bad.returncode != 0 and "started" not in bad.stdout
    assert 'put that call under `if __name__ == "__main__":`' in bad.stderr.splitlines()[-1]
    good = subprocess.run([sys.executable, "guarded.py"], cwd=tmp_path, capture_output=True, text=True)
    assert good.returncode == 0 and good.stdout.strip() == "started", good.stderr


def _job_pid(spec):
    if spec.seed < 0:  # a worker killed outright, as by the out-of-memory killer
        os._exit(1)
    return os.getpid()


def test_shared_workers_reuse_one_pool_across_calls_and_replace_a_broken_one():
    from types import SimpleNamespace

    from mbpg import experiment, shared_workers

    specs = [SimpleNamespace(entry="pid", seed=s) for s in range(4)]
    apart = [set(run_jobs(_job_pid, specs, workers=2, progress=False)) for _ in range(2)]
    assert apart[0].isdisjoint(apart[1])  # a fresh pool per call outside the block
    with shared_workers():
        first = set(run_jobs(_job_pid, specs, workers=2, progress=False))
        with shared_workers():  # nested: the outer block's pool
            second = set(run_jobs(_job_pid, specs, workers=2, progress=False))
        # Every job of both calls ran in the same two workers (a call may keep one of them idle).
        assert len(first | second) <= 2 and os.getpid() not in first | second
        killed = run_jobs(_job_pid, [SimpleNamespace(entry="pid", seed=-1)], workers=2, progress=False)
        assert isinstance(killed[0], JobFailure) and killed[0].error_type == "BrokenProcessPool"
        after = run_jobs(_job_pid, specs, workers=2, progress=False)  # a fresh pool replaces it
        assert all(isinstance(p, int) for p in after) and set(after).isdisjoint(first | second)
    assert experiment._SHARED_POOLS is None
