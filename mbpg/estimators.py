"""Returns, reward-to-go, GAE and baselines: pure numpy functions shared by every learner.

Step-based inputs are time-major ``[T, ...]`` (any trailing batch axes, e.g. ``[T, N]`` from a
:class:`~mbpg.rollout.Batch`); episode-based inputs are padded episodes ``[E, L]`` with a mask.

Baselines follow the policy-search lecture after Deisenroth, Neumann & Peters (2013), "A Survey on
Policy Search for Robotics", Sec. 2.4.1, and Peters & Schaal (2008), "Reinforcement learning of
motor skills with policy gradients", Neural Networks 21, Eqs. (10)-(13): the minimum-variance
baseline of the likelihood-ratio gradient weights the returns by the squared score.
"""

from __future__ import annotations

import numpy as np


def _check_discount(discount: float) -> None:
    if not 0.0 <= discount <= 1.0:
        raise ValueError(f"discount: expected a value in [0, 1], got {discount}")


def discounted_return(rewards: np.ndarray, discount: float, mask: np.ndarray | None = None) -> np.ndarray:
    """Discounted return from the first step of each episode: ``sum_t discount^t r_t``.

    ``rewards [E, L]`` (or ``[L]``), ``mask`` of the same shape (padded steps False) -> ``[E]`` (or ``()``).
    """
    _check_discount(discount)
    rewards = np.asarray(rewards, dtype=np.float64)
    if mask is not None:
        rewards = np.where(mask, rewards, 0.0)
    powers = discount ** np.arange(rewards.shape[-1])
    return (rewards * powers).sum(axis=-1)


def reward_to_go(
    rewards: np.ndarray,
    dones: np.ndarray,
    discount: float,
    bootstrap: np.ndarray | float = 0.0,
) -> np.ndarray:
    """``G_t = r_t + discount * (1 - done_t) * G_{t+1}``, time-major.

    ``rewards [T, ...]``, ``dones [T, ...]`` (True where the episode ends at step ``t``) ->
    ``G [T, ...]``. ``bootstrap [...]`` is the value after the last step of an episode still running
    at the end of the batch (0 for complete episodes).
    """
    _check_discount(discount)
    rewards = np.asarray(rewards, dtype=np.float64)
    dones = np.asarray(dones, dtype=bool)
    if rewards.shape != dones.shape:
        raise ValueError(f"dones: expected shape {rewards.shape} like rewards, got {dones.shape}")
    out = np.empty_like(rewards)
    running = np.broadcast_to(np.asarray(bootstrap, dtype=np.float64), rewards.shape[1:]).copy()
    for t in range(len(rewards) - 1, -1, -1):
        running = rewards[t] + discount * np.where(dones[t], 0.0, running)
        out[t] = running
    return out


def episode_reward_to_go(rewards: np.ndarray, discount: float, mask: np.ndarray | None = None) -> np.ndarray:
    """Reward-to-go of padded episodes, discounted to the episode's start (GPOMDP's form).

    ``Q_t = sum_{k >= t} discount^k r_k`` for ``rewards [E, L]`` -> ``[E, L]``. The factor
    ``discount^k`` counts from the episode's first step, as in the policy-gradient theorem for the
    discounted start-state objective, so that ``sum_t score_t Q_t`` is unbiased for ``grad J``.
    """
    _check_discount(discount)
    rewards = np.asarray(rewards, dtype=np.float64)
    if mask is not None:
        rewards = np.where(mask, rewards, 0.0)
    discounted = rewards * discount ** np.arange(rewards.shape[-1])
    return np.flip(np.cumsum(np.flip(discounted, axis=-1), axis=-1), axis=-1)


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    *,
    discount: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation, Schulman et al. 2016, Eq. (16), time-major.

    ``delta_t = r_t + discount * (1 - terminated_t) * V(s_{t+1}) - V(s_t)`` and
    ``A_t = delta_t + discount * gae_lambda * (1 - done_t) * A_{t+1}`` with
    ``done = terminated | truncated``. ``next_values`` are the values of the true next observations
    (the final observation at a truncation, so a time limit bootstraps instead of counting as a
    terminal state — the bug Pardo et al. 2018 describe). All inputs ``[T, ...]``; returns
    ``(advantages, returns)`` with ``returns = advantages + values`` (the critic's regression target).
    """
    _check_discount(discount)
    if not 0.0 <= gae_lambda <= 1.0:
        raise ValueError(f"gae_lambda: expected a value in [0, 1], got {gae_lambda}")
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    next_values = np.asarray(next_values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)
    for name, arr in (
        ("values", values),
        ("next_values", next_values),
        ("terminated", terminated),
        ("truncated", truncated),
    ):
        if arr.shape != rewards.shape:
            raise ValueError(f"{name}: expected shape {rewards.shape} like rewards, got {arr.shape}")
    deltas = rewards + discount * np.where(terminated, 0.0, next_values) - values
    dones = terminated | truncated
    adv = np.empty_like(deltas)
    running = np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        running = deltas[t] + discount * gae_lambda * np.where(dones[t], 0.0, running)
        adv[t] = running
    return adv, adv + values


def n_step_returns(
    rewards: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    *,
    discount: float,
) -> np.ndarray:
    """Bootstrapped returns to the end of the batch (A2C's n-step targets), time-major ``[T, ...]``.

    ``G_t = r_t + discount * V(s_{t+1})`` where the episode is cut at ``t`` by a time limit or by
    the end of the batch, ``r_t`` alone at a terminal state, and ``r_t + discount * G_{t+1}``
    otherwise. Equals :func:`gae`'s returns with ``gae_lambda=1``.
    """
    _check_discount(discount)
    rewards = np.asarray(rewards, dtype=np.float64)
    next_values = np.asarray(next_values, dtype=np.float64)
    terminated = np.asarray(terminated, dtype=bool)
    truncated = np.asarray(truncated, dtype=bool)
    out = np.empty_like(rewards)
    last = len(rewards) - 1
    running = next_values[last]
    for t in range(last, -1, -1):
        # The batch's last step, and every truncation, bootstrap from the critic.
        follow = next_values[t] if t == last else np.where(truncated[t], next_values[t], running)
        running = rewards[t] + discount * np.where(terminated[t], 0.0, follow)
        out[t] = running
    return out


# ---------------------------------------------------------------------------------------------------
# Baselines for likelihood-ratio gradients on padded episodes.
#
# Each baseline has a leave-one-out form (``leave_one_out=True``): episode ``e``'s baseline is computed
# from the other episodes of the batch only, so it is independent of that episode's own score and the
# gradient estimate stays unbiased. A baseline fitted on the batch that contains the episode biases
# the estimate by O(1/E): REINFORCE with the plain batch average gives exactly (1 - 1/E) grad J.


def leave_one_out_ratio(num: np.ndarray, den: np.ndarray, fallback: np.ndarray | float) -> np.ndarray:
    """``b_e = (sum_j num_j - num_e) / (sum_j den_j - den_e)`` along axis 0 (episodes).

    Where the other episodes carry no weight (``den`` sums to 0 without ``e``) ``fallback`` is used.
    """
    rest_num = num.sum(axis=0, keepdims=True) - num
    rest_den = den.sum(axis=0, keepdims=True) - den
    out = np.broadcast_to(np.asarray(fallback, dtype=np.float64), rest_num.shape).copy()
    np.divide(rest_num, rest_den, out=out, where=rest_den > 1e-300)
    return out


def average_baseline(returns: np.ndarray, *, leave_one_out: bool = False) -> float | np.ndarray:
    """The average return ``b = mean_i R_i`` (the lecture's simplest baseline).

    ``returns [E]`` -> a float, or ``[E]`` with ``leave_one_out`` (the mean of the other returns).
    """
    returns = np.asarray(returns, dtype=np.float64)
    if not leave_one_out:
        return float(np.mean(returns))
    return leave_one_out_ratio(returns, np.ones_like(returns), 0.0)


def time_baseline(reward_to_go: np.ndarray, mask: np.ndarray, *, leave_one_out: bool = False) -> np.ndarray:
    """Per-time-step average reward-to-go ``b_t = mean_i Q_{i,t}`` over the episodes alive at ``t``.

    ``reward_to_go [E, L]``, ``mask [E, L]`` -> ``[L]`` (0 where no episode is alive), or ``[E, L]``
    with ``leave_one_out``.
    """
    mask = np.asarray(mask, dtype=bool)
    values = np.where(mask, reward_to_go, 0.0)
    weight = mask.astype(np.float64)
    if leave_one_out:
        return leave_one_out_ratio(values, weight, 0.0)
    count = weight.sum(axis=0)
    total = values.sum(axis=0)
    return np.divide(total, count, out=np.zeros(total.shape), where=count > 0)


def optimal_baseline(scores: np.ndarray, returns: np.ndarray, *, leave_one_out: bool = False) -> np.ndarray:
    """Component-wise minimum-variance baseline for REINFORCE.

    ``b_h = E[g_h^2 R] / E[g_h^2]`` with ``g = sum_t grad log pi(a_t|s_t)`` the episode's summed
    score: ``scores [E, D]``, ``returns [E]`` -> ``[D]`` (``[E, D]`` with ``leave_one_out``).
    Minimises the variance of each component ``g_h (R - b_h)`` of the gradient estimate (Peters &
    Schaal 2008, Eq. 11). A component whose score is zero in every episode gets the average return.
    """
    scores = np.asarray(scores, dtype=np.float64)
    returns = np.asarray(returns, dtype=np.float64)
    if scores.ndim != 2 or returns.shape != (scores.shape[0],):
        raise ValueError(
            f"scores, returns: expected shapes [E, D] and [E], got {scores.shape} and {returns.shape}"
        )
    sq = scores**2
    num = sq * returns[:, None]
    if leave_one_out:
        return leave_one_out_ratio(num, sq, average_baseline(returns, leave_one_out=True)[:, None])
    den = sq.mean(axis=0)
    return np.divide(num.mean(axis=0), den, out=np.full(den.shape, returns.mean()), where=den > 0)


def optimal_time_baseline(
    step_scores: np.ndarray, rewards: np.ndarray, mask: np.ndarray, *, leave_one_out: bool = False
) -> np.ndarray:
    """Minimum-variance baseline of GPOMDP, per time step and component.

    ``b_{t,h} = E[(sum_{k<=t} g_{k,h})^2 r_t] / E[(sum_{k<=t} g_{k,h})^2]`` (Peters & Schaal 2008,
    Eq. 13), where ``r_t`` is the (discounted) reward at step ``t``: ``step_scores [E, L, D]``,
    ``rewards [E, L]``, ``mask [E, L]`` -> ``[L, D]`` (``[E, L, D]`` with ``leave_one_out``). Padded
    steps carry zero score and reward.
    """
    step_scores = np.asarray(step_scores, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    rewards = np.where(mask, rewards, 0.0)
    cum = np.cumsum(np.where(mask[..., None], step_scores, 0.0), axis=1)
    sq = cum**2 * mask[..., None]
    num = sq * rewards[..., None]
    if leave_one_out:
        return leave_one_out_ratio(num, sq, 0.0)
    den = sq.sum(axis=0)
    return np.divide(num.sum(axis=0), den, out=np.zeros(den.shape), where=den > 0)
