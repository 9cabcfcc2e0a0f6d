"""The vanilla-vs-natural and model-free-vs-model-based pipelines, smoke-tested with tiny budgets."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

from pipelines.cli import main
from pipelines.model_based import run_model_free_vs_model_based
from pipelines.vanilla_natural import _exact, _two_state_start, optima, run_vanilla_vs_natural


def test_vanilla_natural_records_exact_returns_from_the_known_start(tmp_path):
    result = run_vanilla_vs_natural(tmp_path, iterations=2, seeds=(0,), runner="serial", progress=False)
    rows = list(csv.DictReader(open(result.paths["csv"])))
    assert len(rows) == 2 * 2 * 3  # tasks x methods x (start + 2 iterations)
    lq = gym.make("mbpg/LinearQuadratic-v0", preset="scalar").unwrapped
    start_lq = -lq.policy_cost(np.zeros((1, 1)), action_std=1.0, horizon=lq.horizon)
    two = gym.make("mbpg/TwoState-v0").unwrapped
    theta = _two_state_start()
    pi = np.exp(theta.T) / np.exp(theta.T).sum(axis=1, keepdims=True)
    for row in rows:
        if row["iteration"] == "0":
            expected = start_lq if row["task"] == "lq" else two.objective(pi)
            assert float(row["return"]) == pytest.approx(expected, rel=1e-12)
        else:
            assert int(row["steps"]) == 1000 * int(row["iteration"])
    assert result.paths["png"].stat().st_size > 1000
    summary = json.loads(result.paths["summary"].read_text())
    assert {(r["task"], r["method"]) for r in summary["final"]} == {
        (t, m) for t in ("lq", "two_state") for m in ("gpomdp", "nac")
    }


def test_optima_are_the_riccati_cost_and_the_best_deterministic_two_state_policy():
    best = optima()
    lq = gym.make("mbpg/LinearQuadratic-v0", preset="scalar").unwrapped
    K, _ = lq.riccati()
    assert best["lq"] == pytest.approx(-lq.policy_cost(K, horizon=lq.horizon))
    two = gym.make("mbpg/TwoState-v0").unwrapped
    # any stochastic policy is no better than the best deterministic one
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = rng.uniform(size=2)
        assert two.objective(np.array([[p[0], 1 - p[0]], [p[1], 1 - p[1]]])) <= best["two_state"] + 1e-9


def test_exploration_is_the_std_on_lq_and_the_entropy_on_two_state():
    from mbpg.policies import LinearGaussianPolicy, SoftmaxPolicy

    env = gym.make("mbpg/LinearQuadratic-v0", preset="scalar")
    pol = LinearGaussianPolicy(env.observation_space, env.action_space, std=0.5)
    assert _exact("lq", env, pol)[1] == pytest.approx(0.5)
    env2 = gym.make("mbpg/TwoState-v0")
    uniform = SoftmaxPolicy(env2.observation_space, env2.action_space)
    assert _exact("two_state", env2, uniform)[1] == pytest.approx(np.log(2))


def test_model_free_vs_model_based_writes_one_plot_and_a_table(tmp_path):
    result = run_model_free_vs_model_based(
        tmp_path,
        entries=("mpc", "pets", "ppo"),
        mb_budget=200,
        mf_budget=4096,
        seeds=(0,),
        eval_episodes=1,
        runner="serial",
        progress=False,
    )
    rows = {r["entry"]: r for r in result.rows}
    assert rows["pets"]["budget"] == 200 and rows["ppo"]["budget"] == 4096
    # the known-model MPC swings the pendulum up at once; nothing learns -300 in 200 or 4096 steps
    assert rows["mpc (known model)"]["median_steps_to_threshold"] == 0
    assert rows["ppo"]["median_steps_to_threshold"] is None and rows["pets"]["ratio_vs_reference"] is None
    written = {r["entry"] for r in csv.DictReader(open(result.paths["csv"]))}
    assert written == set(rows)
    assert result.paths["png"].stat().st_size > 1000
    # each budget group keeps its own resumable run folder
    assert (tmp_path / "model_based" / "curves.csv").exists() and (tmp_path / "model_free").is_dir()
    assert result.threshold == -300.0  # Pendulum-v1's row of pipelines.tasks.TASKS
    assert result.note is None


def test_a_threshold_the_untrained_policies_reach_is_said_and_gives_no_ratio(tmp_path):
    # HalfCheetah's near-zero untrained actions score about 0, the reference's final return after
    # a few steps: every learner "reaches" it at step 0. The table must not report a ratio of 0.
    result = run_model_free_vs_model_based(
        tmp_path,
        entries=("random", "pets", "ppo"),
        mb_budget=220,
        mf_budget=256,
        threshold=-1e9,
        entry_config={"pets": {"initial_steps": 200, "steps_per_fit": 200, "fit_epochs": 1}},
        seeds=(0,),
        eval_episodes=1,
        eval_points=1,
        runner="serial",
        progress=False,
    )
    rows = {r["entry"]: r for r in result.rows}
    assert rows["pets"]["median_steps_to_threshold"] == 0 and rows["pets"]["ratio_vs_reference"] is None
    assert "already reach the threshold -1e+09" in result.note and "pets" in result.note
    assert json.loads(result.paths["summary"].read_text())["threshold_note"] == result.note


SMALL_PETS = {
    "horizon": 5,
    "num_samples": 50,
    "num_elites": 5,
    "iterations": 2,
    "particles": 2,
    "hidden_sizes": (32, 32),
    "initial_steps": 50,
    "steps_per_fit": 100,
    "fit_epochs": 5,
}


def test_model_free_vs_model_based_on_a_task_it_was_not_built_around(tmp_path):
    # InvertedPendulum-v5: PETS plans with the task's own reward and termination (mbpg.models.mujoco_tasks),
    # the threshold is the task's (950), and a learned-reward PETS runs beside it.
    result = run_model_free_vs_model_based(
        tmp_path,
        env_id="InvertedPendulum-v5",
        entries=("pets", "pets-learned-reward", "ppo"),
        # A small planner: each PETS action plans over 5 x 50 x 2 sampled steps.
        entry_config={name: SMALL_PETS for name in ("pets", "pets-learned-reward")},
        mb_budget=150,
        mf_budget=2048,
        seeds=(0,),
        eval_episodes=1,
        eval_points=2,
        runner="serial",
        progress=False,
    )
    assert result.threshold == 950.0
    rows = {r["entry"]: r for r in result.rows}
    assert set(rows) == {"pets", "pets-learned-reward", "ppo"}
    assert rows["pets"]["group"] == rows["pets-learned-reward"]["group"] == "model-based"
    # Without a threshold of the task's, the reference's median final return is the threshold.
    other = run_model_free_vs_model_based(
        tmp_path / "generic",
        env_id="mbpg/LinearQuadratic-v0",
        entries=("gpomdp", "ppo"),
        mb_budget=10,
        mf_budget=400,
        seeds=(0,),
        eval_episodes=2,
        eval_points=2,
        runner="serial",
        progress=False,
    )
    assert other.threshold == pytest.approx(other.comparison.final_returns("ppo")[0])
    assert other.row("ppo")["seeds_reached"] == 1


def test_model_free_vs_model_based_refuses_bad_entries(tmp_path):
    with pytest.raises(ValueError, match="entries: expected names among"):
        run_model_free_vs_model_based(tmp_path, entries=("ppo", "nope"))
    with pytest.raises(ValueError, match="reference: expected a model-free entry"):
        run_model_free_vs_model_based(tmp_path, entries=("pets", "ppo"), reference="pets")
    with pytest.raises(ValueError, match="mb_budget: expected a positive integer"):
        run_model_free_vs_model_based(tmp_path, entries=("pets", "ppo"), mb_budget=0)
    with pytest.raises(ValueError, match="entries: each name once"):
        run_model_free_vs_model_based(tmp_path, entries=("ppo", "ppo"))
    # A planner with no model of the task is refused before any job starts.
    with pytest.raises(ValueError, match="'mpc \\(known model\\)' cannot run on HalfCheetah-v5"):
        run_model_free_vs_model_based(tmp_path / "never", env_id="HalfCheetah-v5", entries=("mpc", "ppo"))
    assert not (tmp_path / "never").exists()


def test_cli_runs_the_vanilla_natural_pipeline(tmp_path, capsys):
    out = tmp_path / "vn"
    code = main(
        ["vanilla-natural", "--out", str(out), "--iterations", "1", "--seeds", "0", "--runner", "serial"]
        + ["--quiet"]
    )
    assert code == 0
    assert "return/optimum" in capsys.readouterr().out
    assert (out / "curves.png").exists()


def test_vanilla_natural_rerun_with_resume_reads_finished_jobs_back(tmp_path, monkeypatch):
    import pipelines.vanilla_natural as vn

    first = run_vanilla_vs_natural(
        tmp_path, iterations=1, seeds=(0,), tasks=("two_state",), runner="serial", progress=False
    )
    assert len(list((tmp_path / "jobs").glob("*.json"))) == 2

    def must_not_run(job):
        raise AssertionError(f"{job} was finished and should have been read back")

    monkeypatch.setattr(vn, "vanilla_natural_job", must_not_run)
    again = run_vanilla_vs_natural(
        tmp_path, iterations=1, seeds=(0,), tasks=("two_state",), runner="serial", progress=False, resume=True
    )
    assert again.rows == first.rows
    # a different run definition in the same folder is refused, naming what differs
    with pytest.raises(ValueError, match="iterations"):
        run_vanilla_vs_natural(
            tmp_path,
            iterations=2,
            seeds=(0,),
            tasks=("two_state",),
            runner="serial",
            progress=False,
            resume=True,
        )


@pytest.mark.parametrize(
    "script", ["alphago", "imitate_refine", "model_free_vs_model_based", "vanilla_natural"]
)
def test_every_demo_script_reaches_its_pipeline(script):
    # The demos are thin: each hands its arguments to the pipeline's subcommand of `mbpg`.
    import subprocess
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "demos" / f"{script}.py"
    proc = subprocess.run([sys.executable, str(path), "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "--out" in proc.stdout


def test_the_package_exports_every_pipeline_lazily():
    import pipelines

    for name in pipelines.__all__:
        assert callable(getattr(pipelines, name)), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        pipelines.nope  # noqa: B018
