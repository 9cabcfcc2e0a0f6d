"""Exact resumption: a run killed at a random moment and resumed ends bitwise as the uninterrupted one.

A child process trains with ``checkpoint_every``; the parent SIGKILLs it at a seeded random moment
after two checkpoints exist, resumes in this process from ``checkpoint_dir``, and compares the
final parameters (``torch.equal``) and the training curve with a run that was never interrupted.
Three kinds of learner: step-based on-policy (PPO with observation and reward normalisers, on
CartPole), off-policy with a replay buffer (TD3 on Pendulum) and episode-based (GPOMDP on LQ).
"""

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg.checkpoint import CheckpointError, load_resumable_checkpoint
from mbpg.learners import (
    DDPG,
    GPOMDP,
    PPO,
    TD3,
    DDPGConfig,
    LikelihoodRatioConfig,
    PPOConfig,
    TD3Config,
)
from mbpg.learners.base import find_generators
from mbpg.policies import CategoricalMLPPolicy, DeterministicMLPPolicy, LinearGaussianPolicy

ROOT = Path(__file__).resolve().parents[1]

# kind: (env id, total_steps, checkpoint_every)
RUNS = {
    "ppo": ("CartPole-v1", 64 * 20, 3),
    "td3": ("Pendulum-v1", 300, 30),
    "ddpg-ou": ("Pendulum-v1", 300, 30),
    "gpomdp": ("mbpg/LinearQuadratic-v0", 50 * 8 * 16, 2),
}


def build(kind: str, seed: int = 3):
    env_id = RUNS[kind][0]
    env = gym.make(env_id)
    if kind == "ppo":
        policy = CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
        cfg = PPOConfig(
            n_steps=64,
            batch_size=32,
            n_epochs=2,
            value_hidden_sizes=(16,),
            normalize_observation=True,
            normalize_reward=True,
            seed=seed,
        )
        return PPO(policy, cfg), env
    if kind == "td3":
        policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
        cfg = TD3Config(
            learning_starts=50, batch_size=16, buffer_size=1000, critic_hidden_sizes=(16,), seed=seed
        )
        return TD3(policy, cfg), env
    if kind == "ddpg-ou":  # exploration noise with a state (Ornstein-Uhlenbeck)
        policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
        cfg = DDPGConfig(
            learning_starts=50,
            batch_size=16,
            buffer_size=1000,
            critic_hidden_sizes=(16,),
            noise="ornstein-uhlenbeck",
            seed=seed,
        )
        return DDPG(policy, cfg), env
    policy = LinearGaussianPolicy(env.observation_space, env.action_space)
    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", batch_episodes=8, seed=seed)
    return GPOMDP(policy, cfg), env


def train(kind: str, checkpoint_dir=None, resume: bool = False):
    torch.manual_seed(0)  # network initialisation draws from the global generator
    learner, env = build(kind)
    _, total, every = RUNS[kind]
    result = learner.learn(
        env,
        total_steps=total,
        progress=False,
        checkpoint_dir=checkpoint_dir,
        checkpoint_every=every,
        resume=resume,
    )
    return learner, result


CHILD = """
import sys
import torch
torch.set_num_threads(1)
sys.path.insert(0, {root!r})
from tests.test_resume import train
train({kind!r}, checkpoint_dir={ck!r}, resume=True)
"""


class _Forked:
    """A forked child (no interpreter start-up: the fast tests) behind Popen's poll/kill/wait."""

    def __init__(self, kind: str, ck: Path) -> None:
        import multiprocessing

        self.proc = multiprocessing.get_context("fork").Process(target=train, args=(kind, ck, True))
        self.proc.start()

    def poll(self):
        return self.proc.exitcode

    def send_signal(self, sig):
        os.kill(self.proc.pid, sig)

    def wait(self, timeout=None):
        self.proc.join(timeout)
        return self.proc.exitcode


def kill_midway(kind: str, ck: Path, seed: int, *, fresh_interpreter: bool) -> int:
    """Start a child training run, SIGKILL it at a seeded random moment; return its exit code.

    ``fresh_interpreter``: a new ``python`` process (nothing shared with this one, seconds of
    imports) rather than a fork of this one.
    """
    if fresh_interpreter:
        code = CHILD.format(root=str(ROOT), kind=kind, ck=str(ck))
        env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        child = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env)
    else:
        child = _Forked(kind, ck)
    rng = np.random.default_rng(seed)
    deadline = time.monotonic() + 120
    try:
        while not (ck / "previous.pt").exists():  # two checkpoints: the fallback has one to use
            if child.poll() is not None:
                raise AssertionError(f"child ended before its second checkpoint, exit code {child.poll()}")
            if time.monotonic() > deadline:
                raise AssertionError("child wrote no second checkpoint in 120 s")
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.1))
        child.send_signal(signal.SIGKILL)
        return child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGKILL)
            child.wait(timeout=30)


def assert_same_run(a, ra, b, rb):
    for p, q in zip(a.policy.parameters(), b.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    for name in ("steps", "episodes", "return_mean", "return_std"):
        assert np.array_equal(getattr(ra.curve, name), getattr(rb.curve, name), equal_nan=True), name
    assert [u.iteration for u in ra.updates] == [u.iteration for u in rb.updates]
    for u, v in zip(ra.updates, rb.updates, strict=True):
        assert u.values.keys() == v.values.keys()
        assert np.array_equal(list(u.values.values()), list(v.values.values()), equal_nan=True)
    assert (ra.total_steps, ra.total_episodes) == (rb.total_steps, rb.total_episodes)
    assert (a.iteration, a.total_steps, a.total_episodes) == (b.iteration, b.total_steps, b.total_episodes)


def check_kill_and_resume(kind: str, ck: Path, seed: int, *, fresh_interpreter: bool) -> None:
    rc = kill_midway(kind, ck, seed, fresh_interpreter=fresh_interpreter)
    with warnings.catch_warnings(record=True):  # a missing latest is reported below
        saved = load_resumable_checkpoint(ck)
    assert saved is not None
    resumed_at = int(saved[0]["counters"][0])
    if not (ck / "latest.pt").exists():  # killed between the two renames of a rotation
        with pytest.warns(RuntimeWarning, match=r"latest\.pt: no such checkpoint file.*previous\.pt"):
            b, rb = train(kind, checkpoint_dir=ck, resume=True)
    elif kind == "gpomdp":  # and the newest checkpoint is damaged: the previous one is used, with a warning
        path = ck / "latest.pt"
        data = bytearray(path.read_bytes())
        data[len(data) // 2] ^= 0xFF
        path.write_bytes(bytes(data))
        with pytest.warns(RuntimeWarning, match=r"latest\.pt.*checksum mismatch.*previous\.pt"):
            b, rb = train(kind, checkpoint_dir=ck, resume=True)
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a good latest is used without a word
            b, rb = train(kind, checkpoint_dir=ck, resume=True)
    a, ra = train(kind)  # never interrupted (the same cadence of restarts, no files)
    assert_same_run(a, ra, b, rb)
    # The child was killed mid-run (not after it finished), from a checkpoint past the start.
    assert rc == -signal.SIGKILL
    assert 0 < resumed_at < a.iteration


@pytest.mark.skipif(sys.platform == "win32", reason="fork and SIGKILL")
@pytest.mark.parametrize("kind", sorted(RUNS))
def test_killed_run_resumes_bitwise_as_the_uninterrupted_one(kind, tmp_path):
    check_kill_and_resume(
        kind, tmp_path / "ck", {"gpomdp": 0, "ppo": 1, "td3": 2, "ddpg-ou": 3}[kind], fresh_interpreter=False
    )


@pytest.mark.slow
@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
@pytest.mark.parametrize("seed", [10, 11, 12])
@pytest.mark.parametrize("kind", sorted(RUNS))
def test_killed_fresh_interpreter_resumes_bitwise(kind, seed, tmp_path):
    check_kill_and_resume(kind, tmp_path / "ck", seed, fresh_interpreter=True)


def test_truncated_latest_falls_back_to_previous_and_both_bad_is_an_error(tmp_path):
    a, ra = train("gpomdp", checkpoint_dir=tmp_path)
    latest = tmp_path / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:200])
    with pytest.warns(RuntimeWarning, match=r"latest\.pt: not a readable checkpoint"):
        b, rb = train("gpomdp", checkpoint_dir=tmp_path, resume=True)
    assert_same_run(a, ra, b, rb)  # the last two iterations were redone from previous.pt
    (tmp_path / "previous.pt").write_bytes(b"garbage")
    (tmp_path / "latest.pt").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match=r"(?s)latest\.pt.*previous\.pt"):
        train("gpomdp", checkpoint_dir=tmp_path, resume=True)


def test_a_missing_latest_falls_back_to_previous(tmp_path):
    # The window between renaming latest to previous and writing the new latest.
    a, ra = train("gpomdp", checkpoint_dir=tmp_path)
    (tmp_path / "latest.pt").unlink()
    with pytest.warns(RuntimeWarning, match=r"latest\.pt: no such checkpoint file"):
        b, rb = train("gpomdp", checkpoint_dir=tmp_path, resume=True)
    assert_same_run(a, ra, b, rb)


def test_resume_with_nothing_saved_starts_and_a_finished_run_returns_its_result(tmp_path):
    a, ra = train("gpomdp", checkpoint_dir=tmp_path, resume=True)  # nothing there: a fresh start
    b, rb = train("gpomdp", checkpoint_dir=tmp_path, resume=True)  # finished: nothing left to do
    assert_same_run(a, ra, b, rb)


def test_resume_arguments_are_checked(tmp_path):
    learner, env = build("gpomdp")
    with pytest.raises(ValueError, match="resume=True needs checkpoint_dir and checkpoint_every"):
        learner.learn(env, total_steps=100, progress=False, checkpoint_dir=tmp_path, resume=True)
    with pytest.raises(ValueError, match="checkpoint_every: expected a positive integer"):
        learner.learn(env, total_steps=100, progress=False, checkpoint_every=0)
    learner.learn(env, total_steps=400, progress=False, checkpoint_dir=tmp_path, checkpoint_every=1)
    other, env = build("gpomdp")
    with pytest.raises(ValueError, match=r"total_steps=400.*total_steps=500"):
        other.learn(
            env, total_steps=500, progress=False, checkpoint_dir=tmp_path, checkpoint_every=1, resume=True
        )
    # A snapshot written without a cadence cannot be resumed exactly, and says so.
    snap = tmp_path / "snap"
    learner.learn(env, total_steps=100, progress=False, checkpoint_dir=snap)
    with pytest.raises(ValueError, match="without run state"):
        other.learn(
            env, total_steps=100, progress=False, checkpoint_dir=snap, checkpoint_every=1, resume=True
        )


def test_generators_are_found_anywhere_in_the_learner_and_restored_by_load(tmp_path):
    learner, env = build("gpomdp")
    learner.helpers = {"noise": [torch.Generator().manual_seed(5)]}  # nested, not in extra_state
    learner.policy.np_gen = np.random.default_rng(7)
    found = find_generators(learner)
    assert set(found) == {"helpers['noise'][0]", "_policy.np_gen"}
    learner.save(tmp_path / "g.pt")
    expect_t = torch.rand(3, generator=learner.helpers["noise"][0])
    expect_n = learner.policy.np_gen.normal(size=3)
    learner.load(tmp_path / "g.pt")
    assert torch.equal(torch.rand(3, generator=learner.helpers["noise"][0]), expect_t)
    assert np.array_equal(learner.policy.np_gen.normal(size=3), expect_n)
    bare, _ = build("gpomdp")
    with pytest.raises(ValueError, match="holds the generator .* does not have"):
        bare.load(tmp_path / "g.pt")  # a generator the file has and this learner lacks is named


def test_cadence_is_part_of_the_run_and_checkpoint_files_do_not_change_it(tmp_path):
    a, ra = train("gpomdp")
    b, rb = train("gpomdp", checkpoint_dir=tmp_path)
    assert_same_run(a, ra, b, rb)
    torch.manual_seed(0)
    c, env = build("gpomdp")
    rc = c.learn(env, total_steps=RUNS["gpomdp"][1], progress=False)  # no restarts: another run
    assert rc.total_steps == ra.total_steps
    assert not all(
        torch.equal(p, q) for p, q in zip(a.policy.parameters(), c.policy.parameters(), strict=True)
    )


def _forged(path: Path, payload: bytes) -> None:
    """A checkpoint file around ``payload`` with a matching checksum (it passes every check but
    the unpickling of the payload)."""
    import hashlib

    from mbpg.checkpoint import FORMAT, atomic_write

    outer = {
        "format": FORMAT,
        "sha256": hashlib.sha256(payload).hexdigest(),
        "payload": torch.frombuffer(bytearray(payload), dtype=torch.uint8),
    }
    atomic_write(path, lambda fh: torch.save(outer, fh))


class _Touch:
    """Unpickling this creates ``marker`` (if the unpickler runs what a pickle names)."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("payload", ["garbage", "malicious"])
def test_a_payload_that_fails_to_unpickle_falls_back_to_the_previous_checkpoint(tmp_path, payload):
    import io

    from mbpg.checkpoint import load_checkpoint, save_rotating_checkpoint

    save_rotating_checkpoint(tmp_path, {"x": torch.tensor([1.0])})
    save_rotating_checkpoint(tmp_path, {"x": torch.tensor([2.0])})
    marker = tmp_path / "ran"
    if payload == "garbage":
        data = b"not a pickle at all"
    else:
        buf = io.BytesIO()
        torch.save({"x": _Touch(str(marker))}, buf)
        data = buf.getvalue()
    _forged(tmp_path / "latest.pt", data)
    with pytest.raises(CheckpointError, match=r"latest\.pt: the checkpoint's payload cannot be loaded"):
        load_checkpoint(tmp_path / "latest.pt")
    with pytest.warns(
        RuntimeWarning, match=r"(?s)latest\.pt: the checkpoint.s payload cannot be loaded.*previous"
    ):
        state, path = load_resumable_checkpoint(tmp_path)
    assert path.name == "previous.pt" and torch.equal(state["x"], torch.tensor([1.0]))
    assert not marker.exists()  # weights_only: the pickle's callable never ran


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX modes")
@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_atomic_writes_get_the_mode_of_an_ordinary_file(tmp_path, umask):
    from mbpg.checkpoint import atomic_write, save_rotating_checkpoint

    old = os.umask(umask)
    try:
        atomic_write(tmp_path / "a.txt", lambda fh: fh.write(b"new"))
        with open(tmp_path / "ordinary.txt", "w") as fh:
            fh.write("for comparison")
        save_rotating_checkpoint(tmp_path / "ck", {"x": torch.zeros(1)})
        save_rotating_checkpoint(tmp_path / "ck", {"x": torch.ones(1)})
    finally:
        os.umask(old)
    expected = 0o666 & ~umask
    assert (tmp_path / "ordinary.txt").stat().st_mode & 0o777 == expected
    for path in (tmp_path / "a.txt", tmp_path / "ck" / "latest.pt", tmp_path / "ck" / "previous.pt"):
        assert path.stat().st_mode & 0o777 == expected, (path, oct(path.stat().st_mode))
    assert (tmp_path / "a.txt").read_bytes() == b"new"
    assert not list(tmp_path.rglob("*.tmp"))  # no temporary file left beside them
