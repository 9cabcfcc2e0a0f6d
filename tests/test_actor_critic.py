"""PPO, A2C and TRPO: known answers on the first update, refusal of non-finite updates, checkpoints."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

import mbpg  # noqa: F401
from mbpg import estimators as est
from mbpg.learners.a2c import A2C, A2CConfig
from mbpg.learners.base import NonFiniteUpdateError
from mbpg.learners.critics import gae_from_critic
from mbpg.learners.ppo import PPO, PPOConfig
from mbpg.learners.trpo import TRPO, TRPOConfig
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy, LinearFeedbackPolicy
from mbpg.rollout import Batch, Sampler


def cartpole_policy(seed=0):
    torch.manual_seed(seed)
    env = gym.make("CartPole-v1")
    return CategoricalMLPPolicy(env.observation_space, env.action_space)


def params(module):
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach().clone()


def test_ppo_first_minibatch_is_on_policy():
    learner = PPO(cartpole_policy(), PPOConfig(n_steps=256, batch_size=64, n_epochs=2))
    res = learner.learn("CartPole-v1", total_steps=256, progress=False)
    values = res.updates[0].values
    assert values["first_ratio_deviation"] < 1e-6
    assert values["first_clip_fraction"] == 0.0
    assert values["approx_kl"] >= 0.0


def test_a2c_advantages_equal_hand_computed_gae():
    learner = A2C(cartpole_policy(), A2CConfig(n_steps=6, num_envs=2))
    sampler = Sampler("CartPole-v1", num_envs=2, seed=0)
    batch = learner.collect(sampler)
    adv, ret, values = gae_from_critic(learner.critic, batch, discount=0.9, gae_lambda=0.8)
    with torch.no_grad():
        v = learner.critic(torch.as_tensor(batch.obs.reshape(-1, 4))).double().numpy().reshape(6, 2)
        vn = learner.critic(torch.as_tensor(batch.next_obs.reshape(-1, 4))).double().numpy().reshape(6, 2)
    # Hand recursion, column by column.
    for n in range(2):
        running = 0.0
        for t in reversed(range(6)):
            nonterminal = 0.0 if batch.terminated[t, n] else 1.0
            delta = batch.rewards[t, n] + 0.9 * vn[t, n] * nonterminal - v[t, n]
            cont = 0.0 if (batch.terminated[t, n] or batch.truncated[t, n]) else 1.0
            running = delta + 0.9 * 0.8 * cont * running
            assert adv[t, n] == pytest.approx(running, abs=1e-6)
    np.testing.assert_allclose(ret, adv + values)
    np.testing.assert_allclose(values, v, atol=1e-6)
    ref_adv, _ = est.gae(
        batch.rewards, v, vn, batch.terminated, batch.truncated, discount=0.9, gae_lambda=0.8
    )
    np.testing.assert_allclose(adv, ref_adv, atol=1e-6)


def test_trpo_step_respects_the_kl_bound():
    learner = TRPO(cartpole_policy(), TRPOConfig(n_steps=512, target_kl=0.01, n_critic_updates=1))
    res = learner.learn("CartPole-v1", total_steps=1024, progress=False)
    for u in res.updates:
        assert u.values["kl"] <= 0.01 + 1e-9
        if u.values["accepted"]:
            assert u.values["surrogate_improvement"] > 0


@pytest.mark.parametrize(
    "make",
    [
        lambda p: PPO(p, PPOConfig(n_steps=64, batch_size=32, n_epochs=1)),
        lambda p: A2C(p, A2CConfig(n_steps=8)),
        lambda p: TRPO(p, TRPOConfig(n_steps=64, n_critic_updates=1)),
    ],
)
def test_non_finite_loss_is_refused_with_parameters_unchanged(make, monkeypatch):
    policy = cartpole_policy()
    learner = make(policy)
    learner.learn("CartPole-v1", total_steps=64, progress=False)
    before, critic_before = params(policy), params(learner.critic)
    original = policy.logits
    # The logits feed every path a learner takes: distribution(), log_prob(), log_prob_and_entropy().
    monkeypatch.setattr(policy, "logits", lambda obs: original(obs) * float("nan"))
    with pytest.raises(NonFiniteUpdateError, match=f"{learner.name}: non-finite"):
        learner.learn("CartPole-v1", total_steps=64, progress=False)
    assert torch.equal(params(policy), before)
    assert torch.equal(params(learner.critic), critic_before)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # inf - inf in GAE
@pytest.mark.parametrize(
    "make, iteration",
    [
        (lambda p: A2C(p, A2CConfig(n_steps=8)), 8),
        (lambda p: PPO(p, PPOConfig(n_steps=64, batch_size=32, n_epochs=1)), 1),
    ],
)
def test_an_overflowing_value_loss_is_refused(make, iteration):
    policy = cartpole_policy()
    learner = make(policy)
    learner.learn("CartPole-v1", total_steps=64, progress=False)
    with torch.no_grad():  # a diverged critic: values of order 1e38, squared errors overflow
        learner.critic.net[-1].weight.fill_(1e38)
    before, critic_before = params(policy), params(learner.critic)
    message = f"{learner.name}: non-finite loss or gradient at iteration {iteration}"
    with pytest.raises(NonFiniteUpdateError, match=message):
        learner.learn("CartPole-v1", total_steps=64, progress=False)
    assert torch.equal(params(policy), before)
    assert torch.equal(params(learner.critic), critic_before)


def _a2c_case(case):
    if case.startswith("cartpole"):
        env = gym.make("CartPole-v1")
        dtype = torch.float64 if case.endswith("64") else torch.float32
        torch.manual_seed(0)
        policy = CategoricalMLPPolicy(env.observation_space, env.action_space, dtype=dtype)
        # 8 CartPoles autoreset NEXT_STEP: batches hold invalid reset rows.
        return "CartPole-v1", policy, dict(num_envs=8, ent_coef=0.01, normalize_advantage=True)
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    policy = GaussianMLPPolicy(
        env.observation_space, env.action_space, learn_std=case != "pendulum-fixed-std"
    )
    return "Pendulum-v1", policy, dict(num_envs=2, n_steps=16, ent_coef=0.01)


def _reference_gradients(learner, loss):
    """d loss / d (policy, critic parameters), flattened, by autograd on the tensor ``loss``."""
    params_ = list(learner.policy.parameters()) + list(learner.critic.parameters())
    grads = torch.autograd.grad(loss, params_, allow_unused=True)
    pairs = zip(params_, grads, strict=True)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for p, g in pairs])


def _grad_after_update(learner):
    params_ = list(learner.policy.parameters()) + list(learner.critic.parameters())
    return torch.cat([(torch.zeros_like(p) if p.grad is None else p.grad).reshape(-1) for p in params_])


def _reference_log_prob_entropy(policy, obs, actions):
    """Through torch.distributions, not the policies' fused log_prob_and_entropy."""
    dist = policy.distribution(obs)
    return dist.log_prob(actions), dist.entropy()


@pytest.mark.parametrize("case", ["cartpole", "cartpole-64", "pendulum", "pendulum-fixed-std"])
def test_a2c_gradient_is_that_of_its_loss(case):
    """The gradient A2C steps with is d/dtheta of L = -mean(log pi A) + c_v mean((V - R)^2)
    - c_e mean(H) (c_v on the plain MSE, as in Stable-Baselines3), written here from the paper through
    torch.distributions (no clipping: a large max_grad_norm), on batches with invalid reset rows
    (CartPole's 8 envs)."""
    env_id, policy, kwargs = _a2c_case(case)
    learner = A2C(policy, A2CConfig(max_grad_norm=1e9, **kwargs))
    cfg = learner.config
    sampler = Sampler(env_id, num_envs=kwargs["num_envs"], seed=0)
    saw_invalid = False
    for _ in range(6):
        batch = learner.collect(sampler)
        saw_invalid |= not batch.valid.all()
        v = batch.valid
        # The advantages and returns as test_a2c_advantages_equal_hand_computed_gae checks them.
        adv, ret, _ = gae_from_critic(learner.critic, batch, discount=cfg.discount, gae_lambda=cfg.gae_lambda)
        a = adv[v]
        if cfg.normalize_advantage:
            a = (a - a.mean()) / (a.std(ddof=1) + 1e-8)
        obs, actions = torch.as_tensor(batch.obs[v]), torch.as_tensor(batch.actions[v])
        logp, ent = _reference_log_prob_entropy(learner.policy, obs, actions)
        a_t, r_t = torch.as_tensor(a, dtype=logp.dtype), torch.as_tensor(ret[v], dtype=logp.dtype)
        vf = (learner.critic(obs) - r_t).square().mean()
        expected = _reference_gradients(
            learner, -(logp * a_t).mean() + cfg.vf_coef * vf - cfg.ent_coef * ent.mean()
        )
        learner.update(batch)
        tol = 1e-9 if case.endswith("64") else 2e-5
        np.testing.assert_allclose(_grad_after_update(learner), expected, rtol=tol, atol=tol)
    assert saw_invalid == case.startswith("cartpole")


@pytest.mark.parametrize(
    "case, kwargs",
    [
        ("cartpole", dict(ent_coef=0.01)),
        ("cartpole-64", dict(clip_range_vf=0.2)),
        ("pendulum", dict(ent_coef=0.01, clip_range_vf=0.5)),
        ("pendulum-fixed-std", dict(clip_range=None)),
    ],
)
def test_ppo_gradient_is_that_of_the_clipped_objective(case, kwargs):
    """With one minibatch per epoch, PPO's gradient is d/dtheta of Eq. 9 of the PPO paper (clipped
    surrogate, value loss with optional clipping, entropy bonus), written here through
    torch.distributions, at the parameters of that step, on ratios away from 1."""
    env_id, policy, _ = _a2c_case(case)
    cfg = PPOConfig(
        n_steps=64, batch_size=128, n_epochs=3, num_envs=2, learning_rate=3e-2, max_grad_norm=1e9, **kwargs
    )
    learner = PPO(policy, cfg)
    batch = learner.collect(Sampler(env_id, num_envs=2, seed=0))
    # The first n_epochs - 1 epochs, then the reference gradient at the parameters of the last one
    # (an update recomputes the advantages with its critic; the old log-probs are the batch's).
    learner.config = dataclasses.replace(cfg, n_epochs=cfg.n_epochs - 1)
    learner.update(batch)
    learner.config = dataclasses.replace(cfg, n_epochs=1)
    adv, ret, values = gae_from_critic(
        learner.critic, batch, discount=cfg.discount, gae_lambda=cfg.gae_lambda
    )
    v = batch.valid
    obs, actions = torch.as_tensor(batch.obs[v]), torch.as_tensor(batch.actions[v])
    dtype = next(learner.policy.parameters()).dtype
    logp_old, r_t, v_old = (torch.as_tensor(x[v], dtype=dtype) for x in (batch.log_probs, ret, values))
    a = torch.as_tensor(adv[v], dtype=dtype)
    a = (a - a.mean()) / (a.std() + 1e-8)
    logp, ent = _reference_log_prob_entropy(learner.policy, obs, actions)
    assert (logp - logp_old).abs().max() > 1e-3  # off-policy by now: the ratio is not 1
    ratio = (logp - logp_old).exp()
    if cfg.clip_range is None:
        pg = -(ratio * a).mean()
    else:
        pg = -torch.min(ratio * a, ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range) * a).mean()
    value = learner.critic(obs)
    if cfg.clip_range_vf is None:  # c_v weighs the plain MSE, as in Stable-Baselines3
        vf = (value - r_t).square().mean()
    else:
        v_clip = v_old + (value - v_old).clamp(-cfg.clip_range_vf, cfg.clip_range_vf)
        vf = torch.max((value - r_t).square(), (v_clip - r_t).square()).mean()
    expected = _reference_gradients(learner, pg + cfg.vf_coef * vf - cfg.ent_coef * ent.mean())
    out = learner.update(batch)
    tol = 1e-9 if case.endswith("64") else 2e-5
    np.testing.assert_allclose(_grad_after_update(learner), expected, rtol=tol, atol=tol)
    assert out["clip_fraction"] > 0 or cfg.clip_range is None  # the clipped branch was exercised


def _two_step_batch(policy):
    """A hand-built CartPole batch: T=2 steps of one env, rewards 1, no episode end."""
    obs = np.array([[[0.01, 0.0, 0.02, 0.0]], [[0.02, 0.1, 0.01, -0.1]]], dtype=np.float32)
    nxt = np.array([[[0.02, 0.1, 0.01, -0.1]], [[0.03, 0.2, 0.0, -0.2]]], dtype=np.float32)
    actions = np.array([[1], [0]])
    with torch.no_grad():
        logp = policy.log_prob(torch.as_tensor(obs.reshape(2, 4)), torch.as_tensor(actions.reshape(2)))
    no = np.zeros((2, 1), dtype=bool)
    return Batch(
        obs=obs,
        actions=actions,
        rewards=np.ones((2, 1)),
        next_obs=nxt,
        terminated=no,
        truncated=no,
        valid=~no,
        log_probs=logp.double().numpy().reshape(2, 1),
        episode_returns=np.zeros(0),
        episode_lengths=np.zeros(0, dtype=np.int64),
        starts_fresh=np.ones(1, dtype=bool),
    )


@pytest.mark.parametrize("vf_coef", [0.5, 0.25])
@pytest.mark.parametrize(
    "make",
    [
        lambda p, c: A2C(p, A2CConfig(vf_coef=c, max_grad_norm=1e9)),
        lambda p, c: PPO(
            p, PPOConfig(vf_coef=c, max_grad_norm=1e9, n_steps=2, batch_size=2, n_epochs=1, gae_lambda=1.0)
        ),
    ],
    ids=["A2C", "PPO"],
)
def test_value_loss_weight_is_stable_baselines3s(make, vf_coef):
    """vf_coef means what it means in Stable-Baselines3, whose loss has ``vf_coef * F.mse_loss(R, V)``.

    Known answer: a critic with a zero output layer gives V = 0, so with gamma = 0.99, lambda = 1 and
    rewards 1 over two steps (bootstrapped from V = 0) the returns are R = (1.99, 1), SB3's value loss
    is mse = (1.99^2 + 1) / 2 and the gradient on the critic's output bias is
    vf_coef * d mse / dV = vf_coef * mean(2 (V - R)) = -vf_coef * 2.99 (the old ``vf_coef * 0.5 * MSE``
    gave half that). Only the value term reaches the critic's parameters.
    """
    policy = cartpole_policy()
    learner = make(policy, vf_coef)
    with torch.no_grad():
        learner.critic.net[-1].weight.zero_()
        learner.critic.net[-1].bias.zero_()
    out = learner.update(_two_step_batch(policy))
    sb3_mse = torch.nn.functional.mse_loss(torch.tensor([1.99, 1.0]), torch.zeros(2))
    assert out["value_loss"] == pytest.approx(float(sb3_mse), rel=1e-6)
    assert learner.critic.net[-1].bias.grad.item() == pytest.approx(-vf_coef * 2.99, rel=1e-6)


def test_a2c_updates_equal_stable_baselines3s_on_its_rollouts():
    """From SB3's initial weights and on SB3's own rollouts (4 CartPoles, its default settings), mbpg's
    A2C updates step in lockstep with SB3's to float32 rounding (bench/a2c_vs_sb3.py --lockstep).
    SB3 has folded gamma V(terminal obs) into truncated steps' rewards, so every episode end of its
    rollout enters the batch as a cut without bootstrap."""
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    T, N = 5, 4
    torch.manual_seed(0)
    model = sb3.A2C("MlpPolicy", make_vec_env("CartPole-v1", n_envs=N, seed=0), seed=0, device="cpu")
    learner = A2C(cartpole_policy(), A2CConfig(num_envs=N, n_steps=T))
    sp = model.policy
    ours = [*learner.policy.logits_net[::2], *learner.critic.net[::2]]
    theirs = [
        *sp.mlp_extractor.policy_net[::2],
        sp.action_net,
        *sp.mlp_extractor.value_net[::2],
        sp.value_net,
    ]
    with torch.no_grad():
        for a, b in zip(ours, theirs, strict=True):
            a.weight.copy_(b.weight)
            a.bias.copy_(b.bias)
    start = params(sp)
    _, callback = model._setup_learn(40 * T * N, None)
    callback.on_training_start(locals(), globals())
    for _ in range(40):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=T)
        rb = model.rollout_buffer
        ends = np.zeros((T, N), dtype=bool)
        ends[:-1] = rb.episode_starts[1:] > 0.5
        ends[-1] = model._last_episode_starts
        no = np.zeros((T, N), dtype=bool)
        batch = Batch(
            obs=rb.observations.copy(),
            actions=rb.actions.reshape(T, N).astype(np.int64),
            rewards=rb.rewards.astype(np.float64),
            next_obs=np.concatenate([rb.observations[1:], model._last_obs[None]]),
            terminated=ends,
            truncated=no,
            valid=~no,
            log_probs=rb.log_probs.astype(np.float64),
            episode_returns=np.zeros(0),
            episode_lengths=np.zeros(0, dtype=np.int64),
            starts_fresh=~no[0],
        )
        out = learner.update(batch)
        model.train()
        assert out["value_loss"] == pytest.approx(model.logger.name_to_value["train/value_loss"], rel=1e-5)
    assert (params(sp) - start).abs().max() > 1e-3  # the 40 updates moved the weights
    for a, b in zip(ours, theirs, strict=True):
        torch.testing.assert_close(a.weight, b.weight, rtol=0, atol=1e-5)
        torch.testing.assert_close(a.bias, b.bias, rtol=0, atol=1e-5)


def test_a2c_learns_with_any_stochastic_policy():
    env = gym.make("CartPole-v1")
    gelu = CategoricalMLPPolicy(env.observation_space, env.action_space, activation="gelu")
    learner = A2C(gelu, A2CConfig(n_steps=8))
    res = learner.learn("CartPole-v1", total_steps=32, progress=False)
    assert np.isfinite(res.updates[-1].values["policy_loss"])


@pytest.mark.parametrize("cls", [PPO, A2C, TRPO])
def test_deterministic_policy_is_refused_naming_what_fits(cls):
    env = gym.make("Pendulum-v1")
    with pytest.raises(TypeError, match="StochasticPolicy"):
        cls(LinearFeedbackPolicy(env.observation_space, env.action_space))


def test_configs_name_the_bad_field():
    with pytest.raises(ValueError, match="clip_range"):
        PPOConfig(clip_range=-0.1)
    with pytest.raises(ValueError, match="gae_lambda"):
        A2CConfig(gae_lambda=2.0)
    with pytest.raises(ValueError, match="line_search_shrink"):
        TRPOConfig(line_search_shrink=1.0)


@pytest.mark.parametrize(
    "cls, cfg",
    [
        (PPO, PPOConfig(n_steps=64, batch_size=32, n_epochs=1)),
        (A2C, A2CConfig(n_steps=8)),
        (TRPO, TRPOConfig(n_steps=64, n_critic_updates=1)),
    ],
)
def test_checkpoint_restores_policy_critic_and_optimiser(cls, cfg, tmp_path):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    a = cls(GaussianMLPPolicy(env.observation_space, env.action_space), cfg)
    a.learn("Pendulum-v1", total_steps=128, progress=False)
    a.save(tmp_path / "a.pt")
    torch.manual_seed(1)
    b = cls(GaussianMLPPolicy(env.observation_space, env.action_space), cfg)
    b.load(tmp_path / "a.pt")
    assert torch.equal(params(a.policy), params(b.policy)) and torch.equal(params(a.critic), params(b.critic))
    assert b.total_steps == a.total_steps and b.iteration == a.iteration


def test_running_normalizer_matches_numpy_over_several_batches():
    from mbpg.normalization import RunningNormalizer

    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(100, 3))
    norm = RunningNormalizer(3)
    for chunk in np.array_split(data, 7):
        norm.update(chunk)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), atol=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), atol=1e-12)
    y = norm(torch.as_tensor(data)).numpy()
    np.testing.assert_allclose(y.mean(0), 0.0, atol=1e-9)


def test_ppo_observation_normalisation_lives_in_the_policy_and_its_checkpoint(tmp_path):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    policy = GaussianMLPPolicy(env.observation_space, env.action_space)
    cfg = PPOConfig(n_steps=128, batch_size=64, n_epochs=1, normalize_observation=True, normalize_reward=True)
    learner = PPO(policy, cfg)
    learner.learn("Pendulum-v1", total_steps=256, progress=False)
    norm = policy.obs_normalizer
    assert norm is not None and float(norm.count) == 256
    assert learner.critic.normalizer is norm  # shared, not a copy
    # Evaluation sees the normalised inputs: the policy's features are normalised observations.
    obs = np.array([1.0, 0.0, 0.5])
    expected = np.clip((obs - norm.mean.numpy()) / np.sqrt(norm.var.numpy() + 1e-8), -10, 10)
    np.testing.assert_allclose(policy.features(obs).detach().numpy()[0], expected, rtol=1e-5)
    learner.save(tmp_path / "ck.pt")
    other = PPO(GaussianMLPPolicy(env.observation_space, env.action_space), cfg)
    other.load(tmp_path / "ck.pt")
    assert torch.equal(other.policy.obs_normalizer.mean, norm.mean)
    assert other.reward_scaler.stats.count == learner.reward_scaler.stats.count
