"""Validation at the boundary: shapes, NaN, bounds and unsupported spaces are named in the error."""

import numpy as np
import pytest
from gymnasium import spaces

from mbpg.policies import GaussianMLPPolicy, SoftmaxPolicy
from mbpg.spaces import check_action, check_observation, obs_to_tensor, reject_unknown

BOX = spaces.Box(-1.0, 1.0, (2,), np.float64)


def test_observation_shape_and_nan_errors_name_expected_and_actual():
    with pytest.raises(
        ValueError, match=r"obs: expected shape \(2,\) or \[batch, \*\(2,\)\], got shape \(3,\)"
    ):
        check_observation(BOX, np.zeros(3))
    with pytest.raises(ValueError, match="obs: expected finite values"):
        check_observation(BOX, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match=r"obs: expected integers in \[0, 3\)"):
        check_observation(spaces.Discrete(3), 5)
    arr, batched = check_observation(BOX, np.zeros((4, 2)))
    assert batched and arr.shape == (4, 2)


def test_action_errors_name_the_space():
    with pytest.raises(ValueError, match=r"action: expected values in"):
        check_action(BOX, np.array([0.0, 2.0]))
    with pytest.raises(ValueError, match=r"action: expected shape \(2,\), got shape \(1,\)"):
        check_action(BOX, np.array([0.0]))
    with pytest.raises(ValueError, match="action: expected finite"):
        check_action(BOX, np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match=r"action: expected an integer in \[0, 2\)"):
        check_action(spaces.Discrete(2), 2)


def test_unsupported_spaces_are_refused_naming_what_is_supported():
    with pytest.raises(
        TypeError, match="observation_space: expected gymnasium.spaces.Box or gymnasium.spaces.Discrete"
    ):
        SoftmaxPolicy(spaces.MultiBinary(3), spaces.Discrete(2))
    with pytest.raises(TypeError, match="action_space"):
        GaussianMLPPolicy(BOX, spaces.MultiDiscrete([2, 2]))
    with pytest.raises(TypeError, match="unsupported observation space"):
        obs_to_tensor(spaces.MultiBinary(2), np.zeros(2))


def test_unknown_options_are_named():
    with pytest.raises(TypeError, match=r"make_thing: unknown option\(s\) \['colour'\]"):
        reject_unknown({"colour": 1, "size": 2}, ["size"], where="make_thing")


def test_discrete_observations_with_a_start_one_hot_alike_from_numpy_and_torch():
    import torch

    space = spaces.Discrete(3, start=4)
    from_numpy, _ = obs_to_tensor(space, np.array([4, 6]))
    from_torch, _ = obs_to_tensor(space, torch.tensor([4, 6]))
    assert torch.equal(from_numpy, from_torch)
    assert torch.equal(from_numpy, torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))
