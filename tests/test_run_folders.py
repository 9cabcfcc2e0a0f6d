"""Run folders are never silently wrong: keys that identify the configuration, a manifest, a lock,
a writability check before any job, no results from a run that failed whole, job files checked whole,
and files of the ordinary mode."""

import dataclasses
import functools
import json
import os
import re
import signal
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mbpg import run_folder, zoo
from mbpg.experiment import (
    Comparison,
    JobsFailed,
    JobSpec,
    RunFolder,
    RunFolderError,
    compare,
    describe,
    first_difference,
    run_job,
    run_saved_jobs,
)
from mbpg.learners import GPOMDP, LikelihoodRatioConfig
from mbpg.policies import LinearGaussianPolicy

ENV = "mbpg/LinearQuadratic-v0"
CALLS: list[tuple[str, int]] = []


def configured_gpomdp(env, seed, *, learning_rate=0.05):
    CALLS.append(("gpomdp", seed))
    cfg = LikelihoodRatioConfig(
        learning_rate=learning_rate, optimizer="adam", batch_episodes=8, discount=0.95, seed=seed
    )
    return GPOMDP(LinearGaussianPolicy(env.observation_space, env.action_space), cfg)


def other_gpomdp(env, seed):
    return configured_gpomdp(env, seed)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A stand-in for a pipeline's plan: the refiner's name is a setting deep in a keyword."""

    refiner: str
    anchor_coef: float = 1.0


def planned(env, seed, *, plan):
    return configured_gpomdp(env, seed)


def failing(env, seed):
    CALLS.append(("failing", seed))
    raise RuntimeError(f"boom on seed {seed}")


def run(out_dir, entries=None, **kw):
    args = {
        "seeds": (0,),
        "budget": 400,
        "eval_every": 200,
        "eval_episodes": 2,
        "runner": "serial",
        "progress": False,
        "out_dir": out_dir,
        **kw,
    }
    return compare(entries or {"gpomdp": configured_gpomdp}, ENV, **args)


def one_line(exc_info) -> str:
    return str(exc_info.value).splitlines()[0]


# -- 1. a resume never reuses results of another configuration ----------------------------------


def test_describe_tells_factories_and_settings_apart():
    a = describe(functools.partial(configured_gpomdp, learning_rate=0.05))
    assert a == json.loads(json.dumps(a))  # JSON, and equal to itself read back
    assert a == describe(functools.partial(configured_gpomdp, learning_rate=0.05))
    assert a != describe(functools.partial(configured_gpomdp, learning_rate=0.1))
    assert a != describe(functools.partial(other_gpomdp))
    assert describe(configured_gpomdp) == {"__callable__": f"{__name__}.configured_gpomdp"}
    assert describe(functools.partial(planned, Plan("ppo"))) != describe(
        functools.partial(planned, Plan("td3"))
    )
    assert describe(float("nan")) == describe(float("nan"))
    assert describe(np.arange(3)) != describe(np.arange(1, 4))
    net = torch.nn.Linear(2, 1)
    before = describe(net)
    with torch.no_grad():
        net.weight += 1
    assert describe(net) != before
    diff = first_difference(describe({"plan": Plan("ppo")}), describe({"plan": Plan("td3")}))
    assert diff == ("plan.refiner", "ppo", "td3")


def rich_factory():
    """A factory whose keywords hold a dataclass config, a network, an array, a generator and a lambda."""
    torch.manual_seed(0)
    return functools.partial(
        planned,
        plan=Plan("ppo"),
        config=LikelihoodRatioConfig(learning_rate=0.05, seed=3),
        net=torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Tanh()),
        gain=np.eye(2),
        rng=np.random.default_rng(5),
        scale=lambda x: [2 * v for v in x],
        options={2: "b", "a": {1, 2}},
    )


def test_a_key_is_the_same_in_another_process():
    # A resume is another process: the key must not depend on addresses, hash seeds or orders.
    spec = JobSpec("e", rich_factory(), ENV, {"preset": "scalar"}, 1, 400, 200, 2, True)
    code = (
        "import json\nfrom mbpg.experiment import JobSpec\n"
        "from tests.test_run_folders import ENV, rich_factory\n"
        "spec = JobSpec('e', rich_factory(), ENV, {'preset': 'scalar'}, 1, 400, 200, 2, True)\n"
        "print(json.dumps(spec.key()))\n"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONHASHSEED": "123", "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == spec.key()
    assert spec.key()["factory"]["config"]["learning_rate"] == 0.05


def test_resume_with_another_factory_setting_is_refused_naming_the_field(tmp_path):
    run(tmp_path, {"rl": functools.partial(planned, plan=Plan("ppo"))})
    CALLS.clear()
    # The case: the same entry name, another refiner deep in the factory's settings.
    with pytest.raises(ValueError) as info:
        run(tmp_path, {"rl": functools.partial(planned, plan=Plan("td3"))}, resume=True)
    line = one_line(info)
    assert "rl__seed0.json" in line and "factory.plan.refiner: 'ppo' there, 'td3' now" in line, line
    # Another function under the same entry name.
    with pytest.raises(
        ValueError, match=r"rl__seed0\.json.*factory: partial\(.*planned.*there, .*other_gpomdp now"
    ):
        run(tmp_path, {"rl": other_gpomdp}, resume=True)
    # A float setting.
    with pytest.raises(ValueError, match=r"factory\.plan\.anchor_coef: 1\.0 there, 0\.5 now"):
        run(tmp_path, {"rl": functools.partial(planned, plan=Plan("ppo", anchor_coef=0.5))}, resume=True)
    # The environment and the evaluation protocol.
    same = {"rl": functools.partial(planned, plan=Plan("ppo"))}
    with pytest.raises(ValueError, match=r"env_kwargs\.preset: \(absent\) there, 'scalar' now"):
        run(tmp_path, same, resume=True, env_kwargs={"preset": "scalar"})
    with pytest.raises(ValueError, match=r"eval_episodes: 2 there, 3 now"):
        run(tmp_path, same, resume=True, eval_episodes=3)
    with pytest.raises(ValueError, match=r"eval_every: 200 there, 100 now"):
        run(tmp_path, same, resume=True, eval_every=100)
    with pytest.raises(ValueError, match=r"eval_deterministic: True there, False now"):
        run(tmp_path, same, resume=True, eval_deterministic=False)
    assert CALLS == []  # nothing ran
    # The same configuration reads its job back.
    again = run(tmp_path, same, resume=True)
    assert again.jobs["rl"][0]["from_file"] and CALLS == []


def test_an_imitate_refine_run_resumed_with_another_refiner_is_refused(tmp_path):
    # The case end to end: a PPO run folder resumed with the td3 refiner.
    from pipelines.imitate_refine import ImitateRefineConfig, run_imitate_refine

    args = {
        "budget": 512,
        "seeds": (0,),
        "eval_episodes": 1,
        "config": ImitateRefineConfig(demo_episodes=1, bc_epochs=20),
        "runner": "serial",
        "progress": False,
    }
    first = run_imitate_refine(tmp_path, **args)
    again = run_imitate_refine(tmp_path, **args, resume=True)
    assert all(info["from_file"] for by_seed in again.comparison.jobs.values() for info in by_seed.values())
    for entry, by_seed in first.comparison.curves.items():
        assert np.array_equal(by_seed[0].return_mean, again.comparison.curves[entry][0].return_mean)
    with pytest.raises(ValueError) as info:
        run_imitate_refine(tmp_path, **args, resume=True, refiner="td3")
    assert "factory.plan.refiner.name: 'ppo' there, 'td3' now" in one_line(info), one_line(info)


def test_resume_with_other_jobs_is_refused_by_the_manifest(tmp_path):
    run(tmp_path)
    with pytest.raises(RunFolderError, match=r"run\.json: a resume with other jobs.*gpomdp__seed1"):
        run(tmp_path, seeds=(0, 1), resume=True)


def test_checkpoint_resume_with_another_evaluation_protocol_is_refused(tmp_path):
    ck = {"checkpoint_every": 2, "budget": 800}
    run(tmp_path, **ck)
    (tmp_path / "jobs" / "gpomdp__seed0.json").unlink()  # as if killed after its last checkpoint
    assert (tmp_path / "checkpoints" / "gpomdp__seed0" / "latest.pt").is_file()
    CALLS.clear()
    with pytest.raises(RunFolderError) as info:
        run(tmp_path, resume=True, **ck, eval_episodes=4)
    assert "run.json" in one_line(info) and "eval_episodes: 2 there, 4 now" in one_line(info)
    assert CALLS == []  # refused before any job
    # The checkpoint itself holds the job's key: a job handed another protocol refuses it too.
    spec = JobSpec(
        "gpomdp", configured_gpomdp, ENV, {}, 0, 800, 200, 4, True, checkpoint_every=2,
        out_dir=str(tmp_path), resume=True,
    )  # fmt: skip
    with pytest.raises(
        ValueError, match=r"gpomdp__seed0: a checkpoint of another configuration.*eval_episodes"
    ):
        run_job(spec)
    # With the same protocol the job continues from its checkpoint and the run completes.
    done = run(tmp_path, resume=True, **ck)
    assert not done.jobs["gpomdp"][0]["from_file"]


# -- 2. a used folder is never mixed into; one writer at a time ---------------------------------


def test_a_rerun_into_a_used_folder_is_refused_unless_resumed_or_overwritten(tmp_path):
    run(tmp_path, {"a": configured_gpomdp, "b": zoo.lqr_optimal})
    manifest = json.loads((tmp_path / "run.json").read_text())
    assert manifest["format"] == "mbpg-run-v1" and manifest["status"] == "finished"
    assert sorted(manifest["jobs"]) == ["a__seed0", "b__seed0"]
    assert manifest["jobs"]["a__seed0"]["factory"] == describe(configured_gpomdp)
    assert manifest["asked"]["entries"] == ["a", "b"] and manifest["asked"]["budget"] == 400
    before = (tmp_path / "jobs" / "b__seed0.json").read_text()
    CALLS.clear()
    with pytest.raises(RunFolderError) as info:
        run(tmp_path, {"a": configured_gpomdp})
    line = one_line(info)
    assert str(tmp_path) in line and "pass resume" in line and "empty folder" in line, line
    assert str(info.value) == line
    assert CALLS == [] and (tmp_path / "jobs" / "b__seed0.json").read_text() == before
    # Explicitly started clean: the other run's files are gone, not mixed in.
    run(tmp_path, {"a": configured_gpomdp}, overwrite=True)
    assert sorted(p.name for p in (tmp_path / "jobs").iterdir()) == ["a__seed0.json"]
    assert sorted(json.loads((tmp_path / "run.json").read_text())["jobs"]) == ["a__seed0"]
    with pytest.raises(ValueError, match="resume, overwrite: choose one"):
        run(tmp_path, resume=True, overwrite=True)
    # A folder with results but no manifest cannot be checked, so it is not resumed.
    (tmp_path / "run.json").unlink()
    with pytest.raises(RunFolderError, match="no run.json"):
        run(tmp_path, {"a": configured_gpomdp}, resume=True)


def test_a_folder_in_use_is_refused_and_a_killed_holder_does_not_block_it(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import fcntl, os, sys, time\n"
            f"fd = os.open({str(out / 'run.lock')!r}, os.O_RDWR | os.O_CREAT)\n"
            "fcntl.flock(fd, fcntl.LOCK_EX)\n"
            "os.write(fd, f'pid {os.getpid()} on elsewhere'.encode())\n"
            "print('locked', flush=True)\n"
            "time.sleep(120)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        CALLS.clear()
        with pytest.raises(RunFolderError) as info:
            run(out)
        line = one_line(info)
        assert str(out) in line and "in use by another run" in line and f"pid {holder.pid}" in line, line
        assert CALLS == [] and not (out / "run.json").exists()
        holder.send_signal(signal.SIGKILL)  # dies holding the lock: the kernel releases it
        holder.wait(timeout=30)
        run(out)
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(timeout=30)
    assert json.loads((out / "run.json").read_text())["status"] == "finished"


def test_one_process_cannot_hold_a_folder_twice(tmp_path):
    with RunFolder(tmp_path):
        with pytest.raises(RunFolderError, match="in use by another run"):
            RunFolder(tmp_path).open()
    with RunFolder(tmp_path):  # released on exit
        pass


def test_without_flock_a_pid_file_locks_and_a_dead_holders_file_is_stale(tmp_path, monkeypatch):
    monkeypatch.setattr(run_folder, "_fcntl", None)
    with RunFolder(tmp_path):
        assert (tmp_path / "run.lock.pid").is_file()
        with pytest.raises(RunFolderError, match=r"in use by another run.*delete .*run\.lock\.pid"):
            RunFolder(tmp_path).open()
    assert not (tmp_path / "run.lock.pid").exists()
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    import socket

    (tmp_path / "run.lock.pid").write_text(f"pid {int(dead.stdout)} on {socket.gethostname()}\n")
    with RunFolder(tmp_path):  # left by a killed run: taken over
        pass


# -- 3. an out folder that cannot be written is found before any job -----------------------------


def test_an_unwritable_out_dir_is_refused_before_any_job(tmp_path):
    CALLS.clear()
    a_file = tmp_path / "file.txt"
    a_file.write_text("not a folder")
    with pytest.raises(RunFolderError) as info:
        run(a_file)
    assert one_line(info) == f"out_dir: {a_file} is a file, not a folder"
    with pytest.raises(
        RunFolderError, match=rf"out_dir: cannot create the folder {re.escape(str(a_file))}/run"
    ):
        run(a_file / "run")
    specs = [SimpleNamespace(entry="x", seed=0, result_path=a_file / "jobs" / "x.json", key=lambda: {})]
    with pytest.raises(RunFolderError, match="result_path: cannot create the folder"):
        run_saved_jobs(_record, specs, runner="serial", progress=False)
    assert CALLS == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_dir_is_refused_before_any_job(tmp_path):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        CALLS.clear()
        with pytest.raises(RunFolderError, match=rf"out_dir: cannot write in {re.escape(str(out))}"):
            run(out)
        assert CALLS == []
    finally:
        out.chmod(0o755)


def test_a_folder_that_refuses_writes_is_refused_before_any_job(tmp_path, monkeypatch):
    # What a read-only folder does to a process that is not root, simulated (tests may run as root).
    def refuse(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(run_folder.tempfile, "mkstemp", refuse)
    CALLS.clear()
    with pytest.raises(RunFolderError) as info:
        run(tmp_path)
    assert one_line(info) == f"out_dir: cannot write in {tmp_path}: Permission denied"
    assert CALLS == [] and not (tmp_path / "run.json").exists()


def test_a_file_system_without_flock_falls_back_to_the_pid_file(tmp_path, monkeypatch):
    import errno

    class NoFlock:
        LOCK_EX, LOCK_NB, LOCK_UN = 2, 4, 8

        @staticmethod
        def flock(fd, op):
            raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(run_folder, "_fcntl", NoFlock)
    with RunFolder(tmp_path):
        assert (tmp_path / "run.lock.pid").is_file()
        with pytest.raises(RunFolderError, match="in use by another run"):
            RunFolder(tmp_path).open()
    assert not (tmp_path / "run.lock.pid").exists()


def _record(spec):
    CALLS.append((spec.entry, spec.seed))
    return {"value": 1.5}


# -- 4. a run whose every job failed writes no results -------------------------------------------


def test_a_run_whose_every_job_failed_writes_no_results(tmp_path):
    with pytest.raises(JobsFailed) as info:
        run(tmp_path, {"bad": failing}, seeds=(0, 1))
    assert info.value.every and len(info.value.failures) == 2
    assert one_line(info) == (
        "all 2 job(s) failed, no results written; the first: bad (seed 0): RuntimeError: boom on seed 0"
    )
    assert not any((tmp_path / name).exists() for name in ("curves.csv", "curves.png", "summary.json"))
    manifest = json.loads((tmp_path / "run.json").read_text())
    assert manifest["status"] == "failed" and manifest["failed_jobs"] == 2
    with pytest.raises(ValueError, match="nothing to save"):
        info.value.comparison.save(tmp_path)
    # A folder with only a manifest holds no results: a fixed rerun goes ahead.
    run(tmp_path)
    assert (tmp_path / "curves.csv").is_file()


def test_some_failed_jobs_still_save_the_rest(tmp_path):
    with pytest.raises(JobsFailed) as info:
        run(tmp_path, {"ok": zoo.lqr_optimal, "bad": failing})
    assert not info.value.every and one_line(info) == "1 job(s) failed:"
    assert (tmp_path / "curves.csv").is_file()


# -- 5. a hand-edited job file is refused naming the file and the field --------------------------


def _edit(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


EDITS = {
    "non-integer steps": (
        lambda d: d["curve"]["steps"].__setitem__(1, 100.7),
        r"curve\.steps\[1\]: .*100\.7",
    ),
    "negative episodes": (lambda d: d["curve"]["episodes"].__setitem__(0, -1), r"curve\.episodes\[0\]"),
    "string return": (lambda d: d["curve"]["return_mean"].__setitem__(0, "1.0"), r"curve\.return_mean\[0\]"),
    "NaN wall time": (
        lambda d: d["curve"]["wall_time"].__setitem__(0, float("nan")),
        r"curve\.wall_time\[0\]",
    ),
    "NaN return": (
        lambda d: d["curve"]["return_mean"].__setitem__(0, float("nan")),
        r"curve\.return_mean\[0\]: expected a finite number, got nan",
    ),
    "negative std": (lambda d: d["curve"]["return_std"].__setitem__(0, -0.5), r"curve\.return_std\[0\]"),
    "edited return": (lambda d: d["curve"]["return_mean"].__setitem__(0, 0.0), "edited or damaged"),
    "edited key": (lambda d: d["key"].__setitem__("budget", 401), "edited or damaged"),
    "missing curve": (lambda d: d.pop("curve"), "curve: missing"),
    "missing column": (lambda d: d["curve"].pop("return_std"), r"curve\.return_std: missing"),
    "short column": (lambda d: d["curve"]["episodes"].pop(), r"curve\.episodes: expected \d+ points"),
    "steps backwards": (lambda d: d["curve"]["steps"].reverse(), r"curve\.steps\[1\]: .*non-decreasing"),
    "missing key": (lambda d: d.pop("key"), "key: missing"),
    "missing where": (lambda d: d.pop("where"), "where: missing"),
    "wrong pid": (
        lambda d: d["where"].__setitem__("pid", "12"),
        r"where\.pid: expected an integer, got '12'",
    ),
    "missing checksum": (lambda d: d.pop("sha256"), "sha256: missing"),
    "old format": (lambda d: d.pop("format"), "format: expected 'mbpg-job-v2', got None"),
}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished")
    run(out)
    return out


@pytest.mark.parametrize("edit", sorted(EDITS))
def test_a_hand_edited_job_file_is_refused_naming_file_and_field(finished_run, edit):
    path = finished_run / "jobs" / "gpomdp__seed0.json"
    text = path.read_text()
    change, message = EDITS[edit]
    try:
        _edit(path, change)
        with pytest.raises(ValueError) as info:
            run(finished_run, resume=True)
        line = one_line(info)
        assert line.startswith(f"{path}: ") and re.search(message, line), line
        assert "delete it to rerun the job" in line
    finally:
        path.write_text(text)
    run(finished_run, resume=True)  # the untouched file reads back


def test_unparsable_job_files_name_the_file(finished_run):
    path = finished_run / "jobs" / "gpomdp__seed0.json"
    text = path.read_text()
    try:
        for bad, message in ((text[: len(text) // 2], "not a job result"), ("[1, 2]", "a JSON list")):
            path.write_text(bad)
            with pytest.raises(ValueError, match=re.escape(f"{path}: ") + ".*" + message):
                run(finished_run, resume=True)
    finally:
        path.write_text(text)


def test_saved_job_results_are_checked_whole(tmp_path):
    specs = [SimpleNamespace(entry="x", seed=0, result_path=tmp_path / "x.json", key=lambda: {"n": 1})]
    assert run_saved_jobs(_record, specs, runner="serial", progress=False) == [{"value": 1.5}]
    assert run_saved_jobs(_record, specs, runner="serial", progress=False, resume=True) == [{"value": 1.5}]
    path = tmp_path / "x.json"
    _edit(path, lambda d: d["result"].__setitem__("value", 2.5))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": edited or damaged"):
        run_saved_jobs(_record, specs, runner="serial", progress=False, resume=True)
    _edit(path, lambda d: d.pop("result"))
    with pytest.raises(ValueError, match=re.escape(str(path)) + ": result: missing"):
        run_saved_jobs(_record, specs, runner="serial", progress=False, resume=True)


def test_saved_jobs_with_an_out_dir_hold_it_as_a_run_folder(tmp_path):
    def specs(n):
        return [
            SimpleNamespace(
                entry="x", seed=s, result_path=tmp_path / "jobs" / f"x{s}.json", key=lambda: {"n": n}
            )
            for s in (0, 1)
        ]

    CALLS.clear()
    kw = {"runner": "serial", "progress": False, "out_dir": tmp_path}
    assert run_saved_jobs(_record, specs(1), **kw) == [{"value": 1.5}] * 2
    manifest = json.loads((tmp_path / "run.json").read_text())
    assert manifest["jobs"] == {"x0": {"n": 1}, "x1": {"n": 1}} and manifest["status"] == "finished"
    with pytest.raises(RunFolderError, match="holds the results of an earlier run"):
        run_saved_jobs(_record, specs(1), **kw)
    assert run_saved_jobs(_record, specs(1), resume=True, **kw) == [{"value": 1.5}] * 2
    with pytest.raises(ValueError, match=r"x0\.json: a job of another configuration \(n: 1 there, 2 now\)"):
        run_saved_jobs(_record, specs(2), resume=True, **kw)
    assert len(CALLS) == 2  # only the first run ran its jobs
    with RunFolder(tmp_path, resume=True):
        with pytest.raises(RunFolderError, match="in use by another run"):
            run_saved_jobs(_record, specs(1), resume=True, **kw)


# -- 7. output files have the mode of ordinary files ---------------------------------------------


@pytest.mark.skipif(os.name != "posix", reason="POSIX modes")
@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_run_files_get_the_mode_of_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        run(tmp_path, checkpoint_every=2, budget=800)
    finally:
        os.umask(old)
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    names = {p.relative_to(tmp_path).as_posix() for p in files}
    assert {"run.json", "curves.csv", "summary.json", "jobs/gpomdp__seed0.json"} <= names
    assert "checkpoints/gpomdp__seed0/latest.pt" in names
    for p in files:
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, (p, oct(p.stat().st_mode))


def test_a_comparison_loaded_back_keeps_its_curves(finished_run):
    back = Comparison.load_csv(finished_run / "curves.csv")
    assert list(back.curves) == ["gpomdp"]
