"""render_mode of the seed environments: gymnasium's conventions, frames that follow the state."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mbpg.envs
from mbpg.envs import (
    AliasedGridworldEnv,
    ApprenticeshipGridworldEnv,
    ContinuousBanditEnv,
    ContinuousBanditVectorEnv,
    LinearQuadraticEnv,
    LinearQuadraticVectorEnv,
    NACCartPoleEnv,
    RockPaperScissorsEnv,
    TwoStateEnv,
)

IDS = mbpg.envs.registered_ids()
# Small variants where the default is large (the 128 x 128 gridworld).
KWARGS = {"mbpg/ApprenticeshipGridworld-v0": dict(size=16, macrocell=4)}


def _frames_after_steps(env: gym.Env, steps: int, seed: int = 0) -> list[np.ndarray]:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    frames = [env.render()]
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        frames.append(env.render())
        if terminated or truncated:
            env.reset()
    return frames


@pytest.mark.parametrize("env_id", IDS)
def test_make_with_rgb_array_gives_uint8_frames(env_id):
    env = gym.make(env_id, render_mode="rgb_array", **KWARGS.get(env_id, {}))
    assert env.render_mode == "rgb_array"
    assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] > 0
    frames = _frames_after_steps(env, 5)
    for frame in frames:
        assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape == frames[0].shape
        assert frame.min() < frame.max()  # not a blank picture


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_with_render_mode(env_id):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id, render_mode="rgb_array", **KWARGS.get(env_id, {})).unwrapped)
    # Box-bound and precision notices are expected; none may be about rendering.
    assert not [str(w.message) for w in caught if "render" in str(w.message).lower()]


@pytest.mark.parametrize(
    "make",
    [
        lambda mode: NACCartPoleEnv(render_mode=mode),
        lambda mode: LinearQuadraticEnv(preset="cartpole", render_mode=mode),
        lambda mode: AliasedGridworldEnv(render_mode=mode),
        lambda mode: ApprenticeshipGridworldEnv(size=8, macrocell=4, render_mode=mode),
        lambda mode: TwoStateEnv(render_mode=mode),
        lambda mode: RockPaperScissorsEnv(render_mode=mode),
        lambda mode: ContinuousBanditEnv(dim=3, render_mode=mode),
    ],
)
def test_frame_changes_after_a_step(make):
    env = make("rgb_array")
    env.reset(seed=1)
    before = env.render()
    # An action that moves every env: the largest force / a switch / paper / a step east.
    if isinstance(env.action_space, gym.spaces.Box):
        action = env.action_space.high.copy()
    elif isinstance(env, AliasedGridworldEnv) and env.unwrapped._state == 4:
        action = 3
    else:
        action = 1
    env.step(action)
    after = env.render()
    assert before.shape == after.shape
    assert not np.array_equal(before, after)


def test_cartpole_frame_follows_the_cart_and_the_pole():
    env = NACCartPoleEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.unwrapped._state = np.array([0.0, 0.0, 0.0, 0.0])
    centred = env.render()
    env.unwrapped._state = np.array([1.0, 0.0, 0.0, 0.0])
    moved = env.render()
    env.unwrapped._state = np.array([0.0, 0.0, 0.4, 0.0])
    leaning = env.render()
    assert centred.shape == (400, 600, 3)
    # The dark cart body: its mean column moves by 150 px for 1 m.
    cart = lambda f: np.nonzero(np.all(f[285] == (80, 80, 80), axis=-1))[0].mean()  # noqa: E731
    assert cart(moved) - cart(centred) == pytest.approx(150.0, abs=1.0)
    # The blue pole tip is right of the pivot when theta > 0 and above it at theta = 0.
    tip = lambda f: np.argwhere(np.all(f == (40, 80, 200), axis=-1)).mean(axis=0)  # noqa: E731
    assert tip(centred)[1] == pytest.approx(300.0, abs=1.0)
    assert tip(leaning)[1] > 300.0 + 30.0


def test_lq_bar_follows_the_state_sign():
    env = LinearQuadraticEnv(preset="scalar", render_mode="rgb_array")
    env.reset(seed=0)
    blue = np.array([40, 80, 200])
    for value, upper in ((0.5, True), (-0.5, False)):
        env.unwrapped._state = np.array([value])
        frame = env.render()
        rows = np.nonzero(np.all(frame == blue, axis=-1).any(axis=1))[0]
        assert (rows.max() < 100) if upper else (rows.min() >= 100)
    env.unwrapped._state = np.array([1e6])  # beyond the scale: a clipped (red) bar
    assert np.all(env.render() == (200, 40, 40), axis=-1).any()


@pytest.mark.parametrize("env_cls", [AliasedGridworldEnv, TwoStateEnv, RockPaperScissorsEnv])
def test_text_modes(env_cls, capsys):
    env = env_cls(render_mode="ansi")
    env.reset(seed=0)
    first = env.render()
    env.step(1)
    assert isinstance(first, str) and isinstance(env.render(), str)
    human = env_cls(render_mode="human")
    human.reset(seed=0)
    human.step(1)
    assert human.render() is None
    printed = capsys.readouterr().out.splitlines()
    assert printed and env.render().splitlines()[0] in printed


def test_aliased_gridworld_text_marks_the_agent():
    env = AliasedGridworldEnv(render_mode="ansi")
    env.reset(seed=0)
    for cell in range(5):
        env.unwrapped._state = cell
        top, bottom = env.render().splitlines()
        assert top.index("A") == cell and bottom == "X#$#X"


def test_apprenticeship_text_has_a_line_per_row():
    env = ApprenticeshipGridworldEnv(size=8, macrocell=4, render_mode="ansi")
    env.reset(seed=0)
    lines = env.render().splitlines()
    assert len(lines) == 8 and all(len(line) == 8 for line in lines)
    assert sum(line.count("A") for line in lines) == 1
    row, col = divmod(env.unwrapped._state, 8)
    assert lines[row][col] == "A"


@pytest.mark.parametrize(
    "env_cls",
    [
        NACCartPoleEnv,
        LinearQuadraticEnv,
        AliasedGridworldEnv,
        TwoStateEnv,
        RockPaperScissorsEnv,
        ContinuousBanditEnv,
        LinearQuadraticVectorEnv,
        ContinuousBanditVectorEnv,
    ],
)
def test_bad_render_mode_is_refused_by_name(env_cls):
    with pytest.raises(ValueError, match="render_mode.*'rgb'"):
        env_cls(render_mode="rgb")


@pytest.mark.parametrize("env_cls", [NACCartPoleEnv, LinearQuadraticEnv, ContinuousBanditEnv])
def test_continuous_envs_do_not_offer_text(env_cls):
    assert env_cls.metadata["render_modes"] == ["rgb_array"]
    with pytest.raises(ValueError, match="render_mode.*'human'"):
        env_cls(render_mode="human")


def test_render_without_a_mode_warns_and_returns_none():
    env = TwoStateEnv()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("mbpg/LinearQuadratic-v0", dict(preset="cartpole")), ("mbpg/ContinuousBandit-v0", dict(dim=3))],
)
def test_vector_envs_render_one_frame_per_copy(env_id, kwargs):
    vec = gym.make_vec(env_id, num_envs=3, render_mode="rgb_array", **kwargs)
    assert isinstance(vec, (LinearQuadraticVectorEnv, ContinuousBanditVectorEnv))
    vec.reset(seed=0)
    frames = vec.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    assert all(f.dtype == np.uint8 and f.shape == frames[0].shape for f in frames)
    single = gym.make(env_id, render_mode="rgb_array", **kwargs)
    single.reset(seed=0)
    assert frames[0].shape == single.render().shape
    actions = np.stack([np.full(vec.single_action_space.shape, c) for c in (-2.0, 0.0, 2.0)])
    vec.step(actions)
    stepped = vec.render()
    assert not np.array_equal(stepped[0], stepped[2])  # each copy draws its own state / action
    assert vec.render_mode == "rgb_array"


def test_lq_vector_frames_match_the_single_env():
    vec = LinearQuadraticVectorEnv(2, preset="cartpole", render_mode="rgb_array")
    vec.reset(seed=3)
    single = LinearQuadraticEnv(preset="cartpole", render_mode="rgb_array")
    for i, frame in enumerate(vec.render()):
        single.unwrapped._state = vec._states[i].copy()
        np.testing.assert_array_equal(frame, single.render())
