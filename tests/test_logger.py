"""The learner logger (mbpg.logger) and the one CSV writer (mbpg.results.csv_text / write_csv)."""

from __future__ import annotations

import csv
import math

import gymnasium as gym
import numpy as np
import pytest

import mbpg
from mbpg.learners import DDPG, GPOMDP, PPO, DDPGConfig, LikelihoodRatioConfig, PPOConfig
from mbpg.logger import CSV_NAME, FIXED_COLUMNS, Logger, tensorboard_available
from mbpg.policies import DeterministicMLPPolicy, GaussianMLPPolicy, LinearGaussianPolicy
from mbpg.results import csv_text, write_csv

LQ = "mbpg/LinearQuadratic-v0"


def read(path):
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        body = list(reader)
    assert all(len(r) == len(header) for r in body), "every row has the header's columns"
    return header, [dict(zip(header, r, strict=True)) for r in body]


def gpomdp(seed=0):
    env = gym.make(LQ)
    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", batch_episodes=4, seed=seed)
    return GPOMDP(LinearGaussianPolicy(env.observation_space, env.action_space), cfg)


def ppo():
    env = gym.make(LQ)
    cfg = PPOConfig(n_steps=64, num_envs=1, n_epochs=1, batch_size=32, seed=0)
    return PPO(GaussianMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(8,)), cfg)


def ddpg():
    env = gym.make(LQ)
    cfg = DDPGConfig(learning_starts=20, batch_size=16, buffer_size=1000, critic_hidden_sizes=(8,), seed=0)
    return DDPG(DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(8,)), cfg)


# -- rows of learn() ------------------------------------------------------------------------------


@pytest.mark.parametrize("make", [ppo, gpomdp, ddpg], ids=["ppo", "gpomdp", "ddpg (off-policy)"])
def test_learn_writes_one_row_per_update_with_the_counters_times_returns_and_figures(make, tmp_path):
    learner = make()
    env = gym.make(LQ)
    result = learner.learn(env, total_steps=300, progress=False, logger=Logger(tmp_path, formats=("csv",)))
    header, rows = read(tmp_path / CSV_NAME)
    assert header[: len(FIXED_COLUMNS)] == list(FIXED_COLUMNS)
    keys = sorted({k for u in result.updates for k in u.values})
    assert keys and sorted(header[len(FIXED_COLUMNS) :]) == [f"update/{k}" for k in keys]
    assert [int(r["updates"]) for r in rows] == [u.iteration for u in result.updates]
    assert [int(r["steps"]) for r in rows] == [u.steps for u in result.updates]
    assert [int(r["episodes"]) for r in rows] == [u.episodes for u in result.updates]
    assert int(rows[-1]["steps"]) == result.total_steps
    wall = [float(r["wall_time"]) for r in rows]
    cpu = [float(r["cpu_time"]) for r in rows]
    assert wall == sorted(wall) and cpu == sorted(cpu) and cpu[-1] > 0
    for r, u in zip(rows, result.updates, strict=True):
        mean = float(r["return_mean"])
        assert (math.isnan(mean) and math.isnan(u.episode_return_mean)) or mean == u.episode_return_mean
        if int(r["episodes_finished"]):
            assert float(r["return_min"]) <= mean <= float(r["return_max"])
        for k, v in u.values.items():
            assert float(r[f"update/{k}"]) == pytest.approx(v, rel=1e-12, nan_ok=True)
    assert sum(int(r["episodes_finished"]) for r in rows) == result.total_episodes
    # The training curve holds the same returns as the rows that finished episodes.
    finished = [float(r["return_mean"]) for r in rows if int(r["episodes_finished"])]
    assert finished == pytest.approx(list(result.curve.return_mean), rel=1e-12)


def test_every_k_updates_pools_the_episodes_and_writes_the_last_update(tmp_path):
    learner = gpomdp()
    result = learner.learn(gym.make(LQ), total_steps=1000, progress=False, logger=Logger(tmp_path, every=3))
    _, rows = read(tmp_path / CSV_NAME)
    n = len(result.updates)
    expected = [i for i in range(1, n + 1) if i % 3 == 0 or i == n]
    assert [int(r["updates"]) for r in rows] == expected
    assert sum(int(r["episodes_finished"]) for r in rows) == result.total_episodes
    assert all(int(r["episodes_finished"]) == 4 * 3 for r in rows[:-1])  # 4 episodes per batch


def test_a_second_learn_call_appends_and_a_fresh_learner_starts_the_file_afresh(tmp_path):
    logger = Logger(tmp_path, formats=("csv",))
    learner = gpomdp()
    env = gym.make(LQ)
    learner.learn(env, total_steps=200, progress=False, logger=logger)
    first = len(read(tmp_path / CSV_NAME)[1])
    learner.learn(env, total_steps=200, progress=False, logger=logger)
    _, rows = read(tmp_path / CSV_NAME)
    assert [int(r["updates"]) for r in rows] == list(range(1, learner.iteration + 1)) and len(rows) > first
    gpomdp().learn(env, total_steps=200, progress=False, logger=Logger(tmp_path, formats=("csv",)))
    assert len(read(tmp_path / CSV_NAME)[1]) == first


def test_a_resumed_run_logs_the_rows_of_the_uninterrupted_one(tmp_path):
    env = gym.make(LQ)
    kw = dict(total_steps=1200, progress=False, checkpoint_every=2, checkpoint_dir=tmp_path / "ck")
    gpomdp().learn(env, **kw, logger=Logger(tmp_path / "log", formats=("csv",)))
    _, whole = read(tmp_path / "log" / CSV_NAME)
    (tmp_path / "ck" / "latest.pt").unlink()  # interrupted: the last checkpoint lost
    with pytest.warns(RuntimeWarning, match=r"latest\.pt"):
        gpomdp().learn(env, **kw, resume=True, logger=Logger(tmp_path / "log", formats=("csv",)))
    _, resumed = read(tmp_path / "log" / CSV_NAME)
    drop = ("wall_time", "cpu_time")
    assert [{k: v for k, v in r.items() if k not in drop} for r in resumed] == [
        {k: v for k, v in r.items() if k not in drop} for r in whole
    ]


# -- columns --------------------------------------------------------------------------------------


def test_a_key_first_seen_later_widens_the_header_and_earlier_rows_get_empty_cells(tmp_path):
    logger = Logger(tmp_path, formats=("csv",))
    logger.write({"steps": 1, "updates": 1, "update/loss": 0.5}, step=1)
    logger.write({"steps": 2, "updates": 2, "update/loss": 0.25, "update/kl": 0.01}, step=2)
    logger.write({"steps": 3, "updates": 3, "update/kl": 0.02}, step=3)
    logger.close()
    header, rows = read(tmp_path / CSV_NAME)
    assert header == [*FIXED_COLUMNS, "update/loss", "update/kl"]
    assert [(r["update/loss"], r["update/kl"]) for r in rows] == [("0.5", ""), ("0.25", "0.01"), ("", "0.02")]
    assert rows[0]["return_mean"] == ""  # a fixed column a row lacks stays empty
    # A new logger on the folder appends under the header on disk.
    with Logger(tmp_path, formats=("csv",)) as again:
        again.write({"steps": 4, "updates": 4, "update/kl": 0.03}, step=4)
    header2, rows2 = read(tmp_path / CSV_NAME)
    assert header2 == header and len(rows2) == 4 and rows2[-1]["update/kl"] == "0.03"


def test_a_folder_holding_another_csv_is_refused_naming_the_folder(tmp_path):
    (tmp_path / CSV_NAME).write_text("a,b\n1,2\n")
    logger = Logger(tmp_path, formats=("csv",))
    with pytest.raises(ValueError, match=r"Logger\.folder: .*progress\.csv is not a learner log"):
        gpomdp().learn(gym.make(LQ), total_steps=50, progress=False, logger=logger)


# -- arguments ------------------------------------------------------------------------------------


@pytest.mark.parametrize("formats", [("json",), ("csv", "parquet"), "csv", ()])
def test_unknown_formats_are_refused_naming_formats(formats, tmp_path):
    with pytest.raises(ValueError, match=r"Logger\.formats"):
        Logger(tmp_path, formats=formats)


def test_a_folder_that_cannot_be_written_is_refused_naming_folder(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=r"Logger\.folder: cannot write into .*a_file"):
        Logger(blocker / "log")
    with pytest.raises(TypeError, match=r"Logger\.folder: expected a path"):
        Logger(3)


@pytest.mark.parametrize("every", [0, -1, 1.5, True])
def test_every_must_be_a_positive_integer(every, tmp_path):
    with pytest.raises(ValueError, match=r"Logger\.every"):
        Logger(tmp_path, every=every)


def test_learn_refuses_a_logger_that_is_not_one(tmp_path):
    with pytest.raises(TypeError, match=r"logger: expected a mbpg\.logger\.Logger .* got str"):
        gpomdp().learn(gym.make(LQ), total_steps=50, progress=False, logger=str(tmp_path))


def test_the_default_formats_follow_the_tensorboard_package(tmp_path):
    expected = ("csv", "tensorboard") if tensorboard_available() else ("csv",)
    assert Logger(tmp_path).formats == expected
    assert mbpg.Logger is Logger


@pytest.mark.skipif(tensorboard_available(), reason="tensorboard is installed")
def test_naming_tensorboard_without_the_package_says_how_to_install_it(tmp_path):
    with pytest.raises(ImportError, match=r"mbpg\[tensorboard\]"):
        Logger(tmp_path, formats=("tensorboard",))


@pytest.mark.skipif(not tensorboard_available(), reason="needs the tensorboard extra")
def test_tensorboard_gets_the_same_scalars_at_the_environment_steps(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    learner = ppo()
    with Logger(tmp_path, formats=("csv", "tensorboard")) as logger:
        result = learner.learn(gym.make(LQ), total_steps=256, progress=False, logger=logger)
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"rollout/return_mean", "time/wall_time", "time/cpu_time", "time/updates"} <= tags
    assert {f"update/{k}" for k in result.updates[-1].values} <= tags
    loss = events.Scalars("update/policy_loss" if "update/policy_loss" in tags else sorted(tags)[-1])
    assert [e.step for e in loss] == [u.steps for u in result.updates]
    updates = events.Scalars("time/updates")
    assert [e.value for e in updates] == [u.iteration for u in result.updates]


# -- the one CSV writer -----------------------------------------------------------------------------


def test_csv_text_round_trips_floats_and_quotes_only_where_needed(tmp_path):
    rows = [
        {"entry": "a,b", "x": 0.1 + 0.2, "n": 3},
        {"entry": 'say "hi"', "x": float("nan"), "n": None},
        {"entry": "plain", "x": np.float64(1e-300), "n": np.int64(7)},
    ]
    text = csv_text(rows)
    assert text.splitlines()[0] == "entry,x,n"
    assert text.splitlines()[1] == '"a,b",0.30000000000000004,3'
    assert text.splitlines()[2] == '"say ""hi""",nan,'
    path = write_csv(tmp_path / "sub" / "t.csv", rows)
    back = list(csv.DictReader(open(path, newline="")))
    assert [r["entry"] for r in back] == ["a,b", 'say "hi"', "plain"]
    assert float(back[0]["x"]) == 0.1 + 0.2 and float(back[2]["x"]) == 1e-300 and back[1]["n"] == ""


def test_csv_text_takes_sequences_with_columns_and_refuses_mismatched_rows():
    assert csv_text([(1, 2.5), ("x", None)], ["a", "b"]) == "a,b\n1,2.5\nx,\n"
    assert csv_text([{"a": 1}], ["a", "b"], header=False) == "1,\n"
    with pytest.raises(ValueError, match=r"columns: needed"):
        csv_text([(1, 2)])
    with pytest.raises(ValueError, match=r"rows\[1\]: expected 2 values"):
        csv_text([(1, 2), (1, 2, 3)], ["a", "b"])
    with pytest.raises(ValueError, match=r"rows\[0\]: keys \['c'\] are not among the columns"):
        csv_text([{"c": 1}], ["a", "b"])
    assert csv_text([{"a": 1}, {"b": 2}]) == "a,b\n1,\n,2\n"  # columns: the union, in order
