"""ModelEnv on a diverging model: raise (default) or truncate at the last valid state, never NaN."""

from __future__ import annotations

import numpy as np
import pytest

from mbpg.models import LinearModel, ModelEnv


def doubling_env(**kwargs) -> ModelEnv:
    """x' = 2 x + u from x0 = 1: with u = 0 the state is 2^t, so a bound of 10 breaks at t = 3."""
    model = LinearModel([[2.0]], [[1.0]])
    return ModelEnv(
        model,
        reward_fn=lambda x, u, y: -float(y[0] ** 2),
        start_fn=lambda rng: np.ones(1),
        horizon=50,
        **kwargs,
    )


class NaNModel:
    """Gives NaN from the second step on."""

    state_dim, action_dim = 1, 1

    def __init__(self) -> None:
        self.calls = 0

    def step(self, state, action):
        self.calls += 1
        return np.array([np.nan]) if self.calls >= 2 else state + 1.0


def test_default_raises_on_a_state_beyond_the_bound():
    env = doubling_env(state_bound=10.0)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(1))  # 2, 4, 8
    with pytest.raises(FloatingPointError, match="state_bound"):
        env.step(np.zeros(1))  # 16


def test_truncate_stops_at_the_last_valid_state():
    env = doubling_env(state_bound=10.0, on_divergence="truncate")
    obs, _ = env.reset(seed=0)
    seen = []
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(np.zeros(1))
        seen.append(obs[0])
        assert not truncated and info["diverged"] is False
    obs, reward, terminated, truncated, info = env.step(np.zeros(1))
    assert seen == [2.0, 4.0, 8.0]
    # The last valid state, held in place, with the reward of staying there.
    assert obs[0] == 8.0 and reward == -64.0
    assert truncated and not terminated and info["diverged"] is True
    np.testing.assert_array_equal(env.state, [8.0])


def test_truncate_on_non_finite_gives_a_finite_observation():
    env = ModelEnv(
        NaNModel(),
        reward_fn=lambda x, u, y: -float(y[0] ** 2),
        start_fn=lambda rng: np.zeros(1),
        on_divergence="truncate",
    )
    env.reset(seed=0)
    obs, reward, _, truncated, info = env.step(np.zeros(1))
    assert obs[0] == 1.0 and not truncated
    obs, reward, _, truncated, info = env.step(np.zeros(1))
    assert np.all(np.isfinite(obs)) and obs[0] == 1.0 and reward == -1.0
    assert truncated and info["diverged"]


def test_without_a_bound_the_doubling_model_runs_the_horizon():
    env = doubling_env(on_divergence="truncate")
    env.reset(seed=0)
    for _ in range(49):
        _, _, _, truncated, info = env.step(np.zeros(1))
        assert not truncated and not info["diverged"]
    _, _, _, truncated, info = env.step(np.zeros(1))
    assert truncated and not info["diverged"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"on_divergence": "clip"}, "on_divergence"),
        ({"state_bound": 0.0}, "state_bound"),
        ({"state_bound": float("inf")}, "state_bound"),
        ({"state_bound": "10"}, "state_bound"),
    ],
)
def test_bad_options_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        doubling_env(**kwargs)
