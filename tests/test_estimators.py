"""Estimators against hand-computed numbers (in the manner of Tianshou's and rlax's return tests)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mbpg import estimators as est


def test_discounted_return_by_hand():
    rewards = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 0.0]])
    mask = np.array([[True, True, True], [True, True, False]])
    # 1 + 0.5*2 + 0.25*3 = 2.75 ; 4 + 0.5*5 = 6.5
    np.testing.assert_allclose(est.discounted_return(rewards, 0.5, mask), [2.75, 6.5])


def test_reward_to_go_cuts_at_dones_and_bootstraps():
    # One column, episode ends after step 1; the second episode runs past the batch end.
    rewards = np.array([1.0, 2.0, 3.0, 4.0])
    dones = np.array([False, True, False, False])
    g = est.reward_to_go(rewards, dones, 0.9, bootstrap=10.0)
    # t=3: 4 + 0.9*10 = 13; t=2: 3 + 0.9*13 = 14.7; t=1: 2 (done); t=0: 1 + 0.9*2 = 2.8
    np.testing.assert_allclose(g, [2.8, 2.0, 14.7, 13.0])


def test_episode_reward_to_go_counts_discount_from_episode_start():
    rewards = np.array([[1.0, 1.0, 1.0]])
    q = est.episode_reward_to_go(rewards, 0.5)
    # Q_t = sum_{k>=t} 0.5^k: [1.75, 0.75, 0.25]
    np.testing.assert_allclose(q, [[1.75, 0.75, 0.25]])


def test_gae_by_hand():
    r = np.array([1.0, 0.0, 2.0])
    v = np.array([0.5, 1.0, 1.5])
    v_next = np.array([1.0, 7.0, 3.0])  # step 1 is truncated: V(final obs) = 7
    term = np.array([False, False, False])
    trunc = np.array([False, True, False])
    gamma, lam = 0.9, 0.8
    d0 = 1 + 0.9 * 1.0 - 0.5  # 1.4
    d1 = 0 + 0.9 * 7.0 - 1.0  # 5.3
    d2 = 2 + 0.9 * 3.0 - 1.5  # 3.2
    a2 = d2
    a1 = d1  # truncation cuts the recursion
    a0 = d0 + gamma * lam * a1
    adv, ret = est.gae(r, v, v_next, term, trunc, discount=gamma, gae_lambda=lam)
    np.testing.assert_allclose(adv, [a0, a1, a2])
    np.testing.assert_allclose(ret, adv + v)


def test_gae_terminal_does_not_bootstrap():
    adv, _ = est.gae(
        np.array([1.0]),
        np.array([0.25]),
        np.array([100.0]),
        np.array([True]),
        np.array([False]),
        discount=0.99,
        gae_lambda=0.95,
    )
    np.testing.assert_allclose(adv, [0.75])


def test_gae_lambda_one_equals_n_step_returns():
    rng = np.random.default_rng(0)
    T, N = 12, 3
    r = rng.normal(size=(T, N))
    obs_values = rng.normal(size=(T + 1, N))  # V of the observations along each column
    term = rng.random((T, N)) < 0.1
    trunc = (rng.random((T, N)) < 0.1) & ~term
    v = obs_values[:-1]
    v_next = obs_values[1:].copy()
    v_next[trunc] = rng.normal(size=trunc.sum())  # value of the final observation at a truncation
    # After an episode ends the next row starts a new episode: v[t+1] is then its first value,
    # which the recursion never links to step t, as required.
    _, ret = est.gae(r, v, v_next, term, trunc, discount=0.9, gae_lambda=1.0)
    np.testing.assert_allclose(ret, est.n_step_returns(r, v_next, term, trunc, discount=0.9))


def test_gae_lambda_zero_is_td_error():
    r = np.array([1.0, 2.0])
    v = np.array([0.0, 1.0])
    vn = np.array([1.0, 0.5])
    adv, _ = est.gae(r, v, vn, np.zeros(2, bool), np.zeros(2, bool), discount=0.5, gae_lambda=0.0)
    np.testing.assert_allclose(adv, [1 + 0.5 * 1 - 0, 2 + 0.5 * 0.5 - 1])


def test_shape_and_range_errors_name_the_argument():
    with pytest.raises(ValueError, match="dones"):
        est.reward_to_go(np.zeros(3), np.zeros(4, bool), 0.9)
    with pytest.raises(ValueError, match="discount"):
        est.reward_to_go(np.zeros(3), np.zeros(3, bool), 1.5)
    with pytest.raises(ValueError, match="gae_lambda"):
        est.gae(
            np.zeros(2),
            np.zeros(2),
            np.zeros(2),
            np.zeros(2, bool),
            np.zeros(2, bool),
            discount=0.9,
            gae_lambda=-0.1,
        )
    with pytest.raises(ValueError, match="next_values"):
        est.gae(
            np.zeros(2),
            np.zeros(2),
            np.zeros(3),
            np.zeros(2, bool),
            np.zeros(2, bool),
            discount=0.9,
            gae_lambda=0.9,
        )


def test_time_baseline_averages_over_alive_episodes():
    q = np.array([[3.0, 2.0, 1.0], [5.0, 4.0, 0.0]])
    mask = np.array([[True, True, True], [True, True, False]])
    np.testing.assert_allclose(est.time_baseline(q, mask), [4.0, 3.0, 1.0])


def test_optimal_baseline_by_hand():
    scores = np.array([[1.0, 0.0], [2.0, 0.0], [0.0, 0.0]])
    returns = np.array([3.0, 6.0, 9.0])
    b = est.optimal_baseline(scores, returns)
    # b_0 = (1*3 + 4*6 + 0*9) / (1 + 4 + 0) = 27/5; b_1 has no score: the average return 6.
    np.testing.assert_allclose(b, [27 / 5, 6.0])


def test_optimal_baseline_minimises_variance_componentwise():
    rng = np.random.default_rng(1)
    g = rng.normal(size=(4000, 3)) * np.array([1.0, 2.0, 0.5])
    ret = 3.0 + (g**2) @ np.array([1.0, -0.5, 2.0]) + rng.normal(size=4000)
    b = est.optimal_baseline(g, ret)
    for h in range(3):
        # The estimator's mean does not depend on b, so its variance is minimised where its second
        # moment E[g_h^2 (R - b)^2] is: exactly at b_h on these samples.
        def second_moment(c, h=h):
            return np.mean((g[:, h] * (ret - c)) ** 2)

        assert second_moment(b[h]) <= min(second_moment(b[h] + 1e-3), second_moment(b[h] - 1e-3))
        assert second_moment(b[h]) <= second_moment(est.average_baseline(ret))


def test_optimal_time_baseline_by_hand():
    # Two episodes, one parameter; scores per step and rewards per step.
    scores = np.array([[[1.0], [1.0]], [[2.0], [0.0]]])
    rewards = np.array([[1.0, 2.0], [3.0, 0.0]])
    mask = np.array([[True, True], [True, False]])
    b = est.optimal_time_baseline(scores, rewards, mask)
    # t=0: cum scores 1, 2 -> (1*1 + 4*3)/(1+4) = 13/5 ; t=1: only episode 0 alive, cum 2 -> 2
    np.testing.assert_allclose(b, [[13 / 5], [2.0]])


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-10, 10), min_size=1, max_size=8),
    st.floats(0.0, 1.0),
    st.floats(-3, 3),
)
def test_returns_are_linear_in_rewards(rewards, discount, scale):
    r = np.array(rewards)
    dones = np.zeros(len(r), bool)
    dones[-1] = True
    base = est.reward_to_go(r, dones, discount)
    np.testing.assert_allclose(est.reward_to_go(scale * r, dones, discount), scale * base, atol=1e-9)
    np.testing.assert_allclose(est.discounted_return(r, discount), base[0], atol=1e-9)


def test_leave_one_out_baselines_by_hand():
    returns = np.array([3.0, 6.0, 9.0])
    np.testing.assert_allclose(est.average_baseline(returns, leave_one_out=True), [7.5, 6.0, 4.5])
    scores = np.array([[1.0], [2.0], [0.0]])
    # episode 0: (4*6 + 0*9)/(4 + 0) = 6; episode 1: (1*3)/1 = 3; episode 2: (3 + 24)/5 = 5.4
    np.testing.assert_allclose(
        est.optimal_baseline(scores, returns, leave_one_out=True), [[6.0], [3.0], [5.4]]
    )
    q = np.array([[3.0, 2.0], [5.0, 4.0]])
    mask = np.array([[True, True], [True, False]])
    # episode 1 has no other alive episode at t=1 -> 0 (it is padding there anyway)
    np.testing.assert_allclose(est.time_baseline(q, mask, leave_one_out=True), [[5.0, 0.0], [3.0, 2.0]])


def test_leave_one_out_baseline_keeps_reinforce_unbiased_where_the_batch_average_does_not():
    # One-step bandit, score g ~ N(0,1) independent of reward noise, R = 1 + g: E[g (R - b)] = 1 exactly.
    rng = np.random.default_rng(0)
    est_plain, est_loo = [], []
    for _ in range(4000):
        g = rng.normal(size=4)
        r = 1.0 + g
        est_plain.append(np.mean(g * (r - est.average_baseline(r))))
        est_loo.append(np.mean(g * (r - est.average_baseline(r, leave_one_out=True))))
    se = np.std(est_loo) / np.sqrt(len(est_loo))
    assert abs(np.mean(est_loo) - 1.0) < 4 * se
    assert abs(np.mean(est_plain) - 0.75) < 4 * se  # (1 - 1/E) with E = 4
