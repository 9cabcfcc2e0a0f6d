"""Loss terms added to a learner's policy loss (mbpg.learners.loss_terms): known answers, decay,
checkpoints and exact resumption, refusals, and each learner's loss changing by exactly the term."""

import copy
import math
import os
import signal
import sys
import time
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg  # noqa: F401
from mbpg.checkpoint import load_resumable_checkpoint
from mbpg.learners import (
    A2C,
    PPO,
    TD3,
    TRPO,
    A2CConfig,
    BehaviorCloningTerm,
    DDPGConfig,
    KLAnchor,
    LossContext,
    LossTerm,
    PPOConfig,
    SquaredDistanceAnchor,
    TD3Config,
    TRPOConfig,
)
from mbpg.learners import trpo as trpo_module
from mbpg.learners.ddpg import DDPG
from mbpg.learners.loss_terms import DPG_FIELDS, STOCHASTIC_FIELDS
from mbpg.policies import (
    CategoricalMLPPolicy,
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    TanhGaussianPolicy,
)
from mbpg.rollout import Sampler
from tests.test_resume import assert_same_run

CFG = PPOConfig(n_steps=128, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=3)
CARTPOLE = gym.make("CartPole-v1")
PENDULUM = gym.make("Pendulum-v1")


def cartpole_policy(seed=0):
    torch.manual_seed(seed)
    return CategoricalMLPPolicy(CARTPOLE.observation_space, CARTPOLE.action_space)


def pendulum_actor(seed=0):
    torch.manual_seed(seed)
    return DeterministicMLPPolicy(PENDULUM.observation_space, PENDULUM.action_space, hidden_sizes=(16,))


def params(module):
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach().clone()


def perturbed(policy, scale=0.3, seed=1):
    other = copy.deepcopy(policy)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in other.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return other


def stochastic_learner(policy):
    return SimpleNamespace(policy=policy, loss_context_fields=STOCHASTIC_FIELDS, name="fake")


def dpg_learner(policy):
    return SimpleNamespace(policy=policy, loss_context_fields=DPG_FIELDS, name="fake")


class WeightDecay(LossTerm):
    """``c / 2 |theta|^2``: a term whose gradient is known, ``c theta``."""

    name = "weight_decay"

    def __init__(self, c):
        self.c = c

    def __call__(self, ctx):
        return 0.5 * self.c * sum((p**2).sum() for p in ctx.policy.parameters())


class Constant(LossTerm):
    name = "constant"

    def __call__(self, ctx):
        return torch.tensor(3.0)


class Recording(LossTerm):
    """Keeps the contexts it saw; adds zero."""

    name = "recording"

    def __init__(self):
        self.seen = []

    def __call__(self, ctx):
        self.seen.append(ctx)
        return torch.zeros(())


DEMOS_CARTPOLE = (
    np.random.default_rng(0).normal(size=(40, 4)).astype(np.float32),
    np.random.default_rng(1).integers(0, 2, 40),
)
DEMOS_PENDULUM = (
    np.random.default_rng(0).uniform(-1, 1, (40, 3)).astype(np.float32),
    np.random.default_rng(1).uniform(-2, 2, (40, 1)).astype(np.float32),
)


# -- known answers -------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [LinearGaussianPolicy, GaussianMLPPolicy])
def test_kl_anchor_of_two_gaussians_by_hand(cls):
    torch.manual_seed(0)
    policy = cls(PENDULUM.observation_space, PENDULUM.action_space)
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.2)  # LinearGaussianPolicy starts at W = 0: make the means depend on s
    anchor = perturbed(policy)
    term = KLAnchor(anchor, coef=0.7)
    term.bind(stochastic_learner(policy))
    obs = torch.as_tensor(np.random.default_rng(2).normal(size=(9, 3)))
    value = term(LossContext(policy=policy, obs=obs, distribution=policy.distribution(obs)))
    with torch.no_grad():
        p, q = anchor.distribution(obs), policy.distribution(obs)
        ma, sa, m, s = (x.double().numpy() for x in (p.mean, p.stddev, q.mean, q.stddev))
    per_row = (np.log(s / sa) + (sa**2 + (ma - m) ** 2) / (2 * s**2) - 0.5).sum(-1)
    assert per_row.min() > 1e-3
    assert float(value.detach()) == pytest.approx(0.7 * per_row.mean(), rel=1e-5)


def test_kl_anchor_of_two_categoricals_by_hand():
    policy = cartpole_policy()
    anchor = perturbed(policy)
    term = KLAnchor(anchor, coef=2.0)
    term.bind(stochastic_learner(policy))
    obs = torch.as_tensor(np.random.default_rng(3).normal(size=(7, 4)), dtype=torch.float32)
    value = term(LossContext(policy=policy, obs=obs, distribution=policy.distribution(obs)))
    with torch.no_grad():
        pa = torch.softmax(anchor.logits(obs), -1).double().numpy()
        pp = torch.softmax(policy.logits(obs), -1).double().numpy()
    by_hand = (pa * (np.log(pa) - np.log(pp))).sum(-1).mean()
    assert by_hand > 1e-3
    assert float(value.detach()) == pytest.approx(2.0 * by_hand, rel=1e-5)


def test_kl_anchor_of_tanh_gaussians_is_the_pre_tanh_gaussians():
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(PENDULUM.observation_space, PENDULUM.action_space)
    anchor = perturbed(policy)
    term = KLAnchor(anchor, coef=1.0)
    term.bind(stochastic_learner(policy))
    obs = torch.as_tensor(np.random.default_rng(4).normal(size=(5, 3)), dtype=torch.float32)
    value = term(LossContext(policy=policy, obs=obs, distribution=policy.distribution(obs)))
    with torch.no_grad():
        p, q = anchor.distribution(obs).base, policy.distribution(obs).base
        ma, sa, m, s = (x.double().numpy() for x in (p.loc, p.scale, q.loc, q.scale))
    by_hand = (np.log(s / sa) + (sa**2 + (ma - m) ** 2) / (2 * s**2) - 0.5).sum(-1).mean()
    assert float(value.detach()) == pytest.approx(by_hand, rel=1e-5)


def test_squared_distance_anchor_on_a_hand_built_batch():
    box = spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 1.0]), dtype=np.float64)  # half-widths 2, 0.5
    obs_space = spaces.Box(-10, 10, shape=(2,), dtype=np.float64)
    anchor = LinearFeedbackPolicy(obs_space, box, feedback_gain=np.array([[1.0, 0.0], [0.0, 2.0]]))
    policy = LinearFeedbackPolicy(obs_space, box)
    term = SquaredDistanceAnchor(anchor, coef=0.5)
    term.bind(dpg_learner(policy))
    obs = torch.tensor([[1.0, 0.5], [-2.0, 0.25]], dtype=torch.float64)  # anchor: [[-1, -1], [2, -0.5]]
    actions = torch.tensor([[0.0, 0.0], [1.0, 0.5]], dtype=torch.float64)
    q = torch.tensor([-3.0, 1.0], dtype=torch.float64)  # mean |Q| = 2
    value = term(LossContext(policy=policy, obs=obs, actions=actions, q_values=q))
    # ((0 + 1) / 2)^2, ((0 + 1) / 0.5)^2, ((1 - 2) / 2)^2, ((0.5 + 0.5) / 0.5)^2 -> mean 2.125
    assert float(value.detach()) == pytest.approx(0.5 * 2.0 * 2.125, rel=1e-12)


def test_behavior_cloning_gradient_is_the_bc_loss_gradient():
    policy = cartpole_policy()
    term = BehaviorCloningTerm(DEMOS_CARTPOLE, coef=0.3, batch_size=16, seed=5)
    term.bind(stochastic_learner(policy))
    obs = torch.zeros(3, 4)
    value = term(LossContext(policy=policy, obs=obs, distribution=policy.distribution(obs)))
    grads = torch.autograd.grad(value, list(policy.parameters()))
    idx = torch.randint(40, (16,), generator=torch.Generator().manual_seed(5))
    o, a = torch.as_tensor(DEMOS_CARTPOLE[0])[idx], torch.as_tensor(DEMOS_CARTPOLE[1])[idx]
    bc = -0.3 * policy.log_prob(o, a).mean()
    assert float(value.detach()) == pytest.approx(float(bc.detach()), rel=1e-6)
    for g, h in zip(grads, torch.autograd.grad(bc, list(policy.parameters())), strict=True):
        torch.testing.assert_close(g, h)
    # The next call draws the next rows of the term's own generator.
    assert not torch.equal(term.sample()[0], o)


def test_behavior_cloning_of_a_deterministic_policy_is_td3_bc_squared_error():
    policy = pendulum_actor()
    demos = SimpleNamespace(observations=DEMOS_PENDULUM[0], actions=DEMOS_PENDULUM[1])  # as Demonstrations
    term = BehaviorCloningTerm(demos, coef=0.4, batch_size=8, seed=1)
    term.bind(dpg_learner(policy))
    obs = torch.zeros(4, 3)
    q = torch.tensor([1.0, -2.0, 3.0, -6.0])  # mean |Q| = 3
    value = term(LossContext(policy=policy, obs=obs, actions=policy(obs), q_values=q))
    idx = torch.randint(40, (8,), generator=torch.Generator().manual_seed(1))
    o, a = torch.as_tensor(DEMOS_PENDULUM[0])[idx], torch.as_tensor(DEMOS_PENDULUM[1])[idx]
    with torch.no_grad():
        by_hand = 0.4 * 3.0 * (((policy(o) - a) / 2.0) ** 2).mean()
    assert float(value.detach()) == pytest.approx(float(by_hand), rel=1e-6)


# -- decay ---------------------------------------------------------------------------------------


def test_kl_anchor_decays_after_every_ppo_update_and_logs_its_value():
    cfg = PPOConfig(**{**vars(CFG), "n_epochs": 1})
    term = KLAnchor(cartpole_policy(seed=1), coef=2.0, decay=0.5)
    learner = PPO(cartpole_policy(), cfg, loss_terms=[term])
    res = learner.learn("CartPole-v1", total_steps=384, progress=False)
    assert [u.values["loss_term/kl_anchor/coef"] for u in res.updates] == [2.0, 1.0, 0.5]
    assert all(u.values["loss_term/kl_anchor"] > 0 for u in res.updates)
    assert term.coef == 0.25


def test_squared_distance_anchor_decays_after_every_actor_step():
    term = SquaredDistanceAnchor(pendulum_actor(), coef=5.0, decay=0.9)
    cfg = TD3Config(batch_size=16, critic_hidden_sizes=(16,), learning_starts=50)
    learner = TD3(pendulum_actor(), cfg, loss_terms=[term])
    res = learner.learn("Pendulum-v1", total_steps=120, progress=False)
    actor_steps = [u for u in res.updates if "actor_loss" in u.values]
    assert len(actor_steps) == learner.critic_updates // 2 > 10  # policy_delay 2
    coefs = [u.values["loss_term/squared_distance_anchor/coef"] for u in actor_steps]
    assert coefs[:2] == [5.0, pytest.approx(4.5)]
    assert term.coef == pytest.approx(5.0 * 0.9 ** len(actor_steps))
    others = [u for u in res.updates if "actor_loss" not in u.values]
    assert others and all("loss_term/squared_distance_anchor" not in u.values for u in others)


# -- each learner's loss changes by exactly the term ------------------------------------------------


def test_ppo_with_a_zero_weight_term_trains_bitwise_as_without():
    plain = PPO(cartpole_policy(), CFG)
    anchor = cartpole_policy(5)
    anchored = PPO(cartpole_policy(), CFG, loss_terms=[KLAnchor(anchor, coef=0.0)])
    constant = PPO(cartpole_policy(), CFG, loss_terms=[Constant()])
    for learner in (plain, anchored, constant):
        learner.res = learner.learn("CartPole-v1", total_steps=256, progress=False)
    for other in (anchored, constant):
        assert torch.equal(params(plain.policy), params(other.policy))
        assert torch.equal(params(plain.critic), params(other.critic))
    assert constant.res.updates[-1].values["loss_term/constant"] == 3.0
    assert anchored.res.updates[-1].values["loss_term/kl_anchor"] == 0.0


def _record_first_step(learner, target, attr, seen, monkeypatch):
    """Record the policy's gradient when ``target.attr`` (an optimiser step) is first called."""
    original = getattr(target, attr)

    def step(*args, **kwargs):
        if not seen:
            seen.append([p.grad.detach().clone() for p in learner.policy.parameters()])
        return original(*args, **kwargs)

    monkeypatch.setattr(target, attr, step)


def _make(kind, terms):
    """A fresh learner (the same initialisation every call) and the optimiser step to watch."""
    if kind == "PPO":
        cfg = PPOConfig(n_steps=64, batch_size=32, n_epochs=1, max_grad_norm=1e9)  # no clipping
        learner = PPO(cartpole_policy(), cfg, loss_terms=terms)
        return learner, "CartPole-v1", learner.optimizer
    if kind == "A2C":
        learner = A2C(cartpole_policy(), A2CConfig(n_steps=16, max_grad_norm=1e9), loss_terms=terms)
        return learner, "CartPole-v1", learner.optimizer
    cfg = DDPGConfig(batch_size=16, critic_hidden_sizes=(16,), learning_starts=0)
    learner = DDPG(pendulum_actor(), cfg, loss_terms=terms)
    rng = np.random.default_rng(0)
    obs, nxt = rng.normal(size=(32, 3)), rng.normal(size=(32, 3))
    learner.add_transitions(obs, rng.uniform(-2, 2, (32, 1)), rng.normal(size=32), nxt, np.zeros(32))
    return learner, "Pendulum-v1", learner.actor_optimizer


@pytest.mark.parametrize("kind", ["PPO", "A2C", "DDPG"])
def test_the_term_gradient_is_added_to_the_policy_gradient(kind, monkeypatch):
    c = 0.25
    grads, theta = {}, None
    for key, terms in (("plain", ()), ("term", (WeightDecay(c),))):
        learner, env_id, optimizer = _make(kind, terms)
        theta = [p.detach().clone() for p in learner.policy.parameters()]
        seen = []
        _record_first_step(learner, optimizer, "step", seen, monkeypatch)
        learner.update(learner.collect(Sampler(env_id, seed=0)))
        grads[key] = seen[0]
    for g_term, g_plain, t in zip(grads["term"], grads["plain"], theta, strict=True):
        torch.testing.assert_close(g_term - g_plain, c * t, rtol=1e-4, atol=1e-6)
    assert any(float(t.abs().max()) > 0 for t in theta)


def test_trpo_subtracts_the_term_from_the_surrogate_it_ascends(monkeypatch):
    seen = []
    original = trpo_module.conjugate_gradient

    def cg(fvp, b, **kwargs):
        seen.append(b.detach().clone())
        return original(fvp, b, **kwargs)

    monkeypatch.setattr(trpo_module, "conjugate_gradient", cg)
    c = 0.5
    for terms in ((), (WeightDecay(c),)):
        learner = TRPO(cartpole_policy(), TRPOConfig(n_steps=64, n_critic_updates=1), loss_terms=terms)
        theta = params(learner.policy)
        res = learner.update(learner.collect(Sampler("CartPole-v1", seed=0)))
    g_plain, g_term = seen
    torch.testing.assert_close(g_plain - g_term, c * theta, rtol=1e-4, atol=1e-6)
    assert res["loss_term/weight_decay"] == pytest.approx(0.5 * c * float(theta @ theta), rel=1e-6)


def test_trpo_line_search_sees_the_same_bc_rows_at_every_trial():
    term = BehaviorCloningTerm(DEMOS_CARTPOLE, coef=1.0, batch_size=8, seed=2)
    cfg = TRPOConfig(n_steps=64, n_critic_updates=1, target_kl=1e-6, line_search_max_iterations=5)
    learner = TRPO(cartpole_policy(), cfg, loss_terms=[term])
    sampler = Sampler("CartPole-v1", seed=0)
    for _ in range(2):
        learner.update(learner.collect(sampler))
    # One draw per update whatever the number of trials.
    reference = torch.Generator().manual_seed(2)
    for _ in range(2):
        torch.randint(40, (8,), generator=reference)
    assert torch.equal(term.generator.get_state(), reference.get_state())


def test_the_context_holds_what_each_learner_offers():
    rec = Recording()
    learner = PPO(cartpole_policy(), PPOConfig(n_steps=64, batch_size=32, n_epochs=1), loss_terms=[rec])
    learner.learn("CartPole-v1", total_steps=128, progress=False)
    assert len(rec.seen) == 4 and [c.update for c in rec.seen] == [0, 0, 1, 1]
    ctx = rec.seen[0]
    assert ctx.obs.shape == (32, 4) and ctx.actions is None and ctx.q_values is None
    assert isinstance(ctx.distribution, torch.distributions.Categorical) and ctx.policy is learner.policy
    assert ctx.distribution.logits.requires_grad

    rec = Recording()
    cfg = TD3Config(batch_size=16, critic_hidden_sizes=(16,), learning_starts=50)
    learner = TD3(pendulum_actor(), cfg, loss_terms=[rec])
    learner.learn("Pendulum-v1", total_steps=60, progress=False)
    ctx = rec.seen[0]
    assert ctx.obs.shape == (16, 3) and ctx.actions.shape == (16, 1) and ctx.q_values.shape == (16,)
    assert ctx.distribution is None and ctx.actions.requires_grad


def test_the_anchor_is_a_frozen_copy_of_raw_observations():
    policy = cartpole_policy()
    term = KLAnchor(policy, coef=1.0)
    learner = PPO(policy, PPOConfig(**{**vars(CFG), "normalize_observation": True}), loss_terms=[term])
    assert learner.policy.obs_normalizer is not None and term.anchor.obs_normalizer is None
    learner.learn("CartPole-v1", total_steps=128, progress=False)
    assert term.anchor is not policy and all(not p.requires_grad for p in term.anchor.parameters())
    assert not torch.equal(params(term.anchor), params(policy))


def test_a_strong_kl_anchor_keeps_the_policy_near_the_anchor():
    anchor = cartpole_policy(seed=1)
    with torch.no_grad():
        anchor.logits_net[-1].weight.mul_(30.0)  # a confident anchor, as behaviour cloning leaves one
    obs = torch.randn(512, 4, generator=torch.Generator().manual_seed(0))

    def kl(policy):
        with torch.no_grad():
            return float(
                torch.distributions.kl_divergence(anchor.distribution(obs), policy.distribution(obs)).mean()
            )

    pulled = PPO(copy.deepcopy(anchor), CFG, loss_terms=[KLAnchor(anchor, coef=1e3)])
    free = PPO(copy.deepcopy(anchor), CFG)
    pulled.learn("CartPole-v1", total_steps=1024, progress=False)
    free.learn("CartPole-v1", total_steps=1024, progress=False)
    assert kl(free.policy) > 0.1
    assert kl(pulled.policy) < 2e-3


# -- checkpoints -----------------------------------------------------------------------------------


def build(kind, seed=3):
    torch.manual_seed(0)
    if kind == "ppo":
        policy = CategoricalMLPPolicy(CARTPOLE.observation_space, CARTPOLE.action_space, hidden_sizes=(16,))
        cfg = PPOConfig(n_steps=64, batch_size=32, n_epochs=2, value_hidden_sizes=(16,), seed=seed)
        terms = [
            KLAnchor(perturbed(policy), coef=1.0, decay=0.8),
            BehaviorCloningTerm(DEMOS_CARTPOLE, coef=0.5, decay=0.9, batch_size=16, seed=seed),
        ]
        return PPO(policy, cfg, loss_terms=terms), "CartPole-v1"
    policy = DeterministicMLPPolicy(PENDULUM.observation_space, PENDULUM.action_space, hidden_sizes=(16,))
    cfg = TD3Config(learning_starts=50, batch_size=16, buffer_size=1000, critic_hidden_sizes=(16,), seed=seed)
    terms = [
        SquaredDistanceAnchor(perturbed(policy), coef=0.4, decay=0.99),
        BehaviorCloningTerm(DEMOS_PENDULUM, coef=0.2, decay=0.99, batch_size=16, seed=seed),
    ]
    return TD3(policy, cfg, loss_terms=terms), "Pendulum-v1"


RUNS = {"ppo": (64 * 16, 3), "td3": (300, 30)}


def train(kind, checkpoint_dir=None, resume=False):
    learner, env = build(kind)
    total, every = RUNS[kind]
    result = learner.learn(
        env,
        total_steps=total,
        progress=False,
        checkpoint_dir=checkpoint_dir,
        checkpoint_every=every,
        resume=resume,
    )
    return learner, result


@pytest.mark.skipif(sys.platform == "win32", reason="fork and SIGKILL")
@pytest.mark.parametrize("kind", sorted(RUNS))
def test_killed_run_with_loss_terms_resumes_bitwise(kind, tmp_path):
    import multiprocessing

    ck = tmp_path / "ck"
    child = multiprocessing.get_context("fork").Process(target=train, args=(kind, ck, True))
    child.start()
    deadline = time.monotonic() + 120
    try:
        while not (ck / "previous.pt").exists():
            assert child.exitcode is None, f"child ended before its second checkpoint: {child.exitcode}"
            assert time.monotonic() < deadline, "no second checkpoint in 120 s"
            time.sleep(0.005)
        time.sleep(np.random.default_rng(len(kind)).uniform(0.0, 0.05))
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.join(30)
    assert child.exitcode == -signal.SIGKILL
    resumed_at = int(load_resumable_checkpoint(ck)[0]["counters"][0])
    b, rb = train(kind, checkpoint_dir=ck, resume=True)
    a, ra = train(kind)
    assert_same_run(a, ra, b, rb)
    assert 0 < resumed_at < a.iteration
    for x, y in zip(a.loss_terms, b.loss_terms, strict=True):
        assert x.coef == y.coef and x.coef < 0.5
        if isinstance(x, BehaviorCloningTerm):
            assert torch.equal(x.generator.get_state(), y.generator.get_state())
    keys = [k for u in ra.updates for k in u.values if k.startswith("loss_term/")]
    assert {k.split("/")[1] for k in keys} == {t.name for t in a.loss_terms}


@pytest.mark.parametrize("kind", sorted(RUNS))
def test_terms_state_is_saved_and_loaded(kind, tmp_path):
    learner, env = build(kind)
    learner.learn(env, total_steps=RUNS[kind][0] // 2, progress=False)
    learner.save(tmp_path / "ck.pt")
    other, _ = build(kind, seed=7)
    for term in other.loss_terms:
        with torch.no_grad():
            for p in term.anchor.parameters() if hasattr(term, "anchor") else ():
                p.add_(1.0)
    other.load(tmp_path / "ck.pt", config="checkpoint")
    for x, y in zip(learner.loss_terms, other.loss_terms, strict=True):
        assert x.coef == y.coef < 0.4  # decayed, and restored
        if hasattr(x, "anchor"):
            assert torch.equal(params(x.anchor), params(y.anchor))
        else:
            assert torch.equal(x.generator.get_state(), y.generator.get_state())
            assert torch.equal(x.sample()[0], y.sample()[0])


def test_a_checkpoint_with_other_terms_is_refused_and_the_learner_is_unchanged(tmp_path):
    learner, env = build("ppo")
    learner.learn(env, total_steps=128, progress=False)
    learner.save(tmp_path / "terms.pt")
    for terms, names in (
        ((), "none"),
        ((KLAnchor(cartpole_policy(), coef=1.0),), r"\['kl_anchor' \(KLAnchor\)\]"),
    ):
        plain = PPO(
            CategoricalMLPPolicy(CARTPOLE.observation_space, CARTPOLE.action_space, hidden_sizes=(16,)),
            PPOConfig(n_steps=64, batch_size=32, n_epochs=2, value_hidden_sizes=(16,), seed=3),
            loss_terms=terms,
        )
        plain.learn(env, total_steps=64, progress=False)
        before = (params(plain.policy), params(plain.critic), plain.total_steps)
        coefs = [t.coef for t in plain.loss_terms]
        with pytest.raises(
            ValueError,
            match=r"terms\.pt: the checkpoint's loss terms are \['kl_anchor' \(KLAnchor\), "
            rf"'behavior_cloning' \(BehaviorCloningTerm\)\], this PPO learner's are {names}",
        ):
            plain.load(tmp_path / "terms.pt")
        assert torch.equal(params(plain.policy), before[0]) and torch.equal(params(plain.critic), before[1])
        assert plain.total_steps == before[2] and [t.coef for t in plain.loss_terms] == coefs
    # DDPG/TD3 keep the terms in their own extra state (so DynaPG carries them): refused alike.
    td3, env = build("td3")
    td3.learn(env, total_steps=60, progress=False)
    td3.save(tmp_path / "td3.pt")
    bare = TD3(pendulum_actor(), TD3Config(learning_starts=50, batch_size=16, critic_hidden_sizes=(16,)))
    with pytest.raises(ValueError, match=r"TD3: the checkpoint's loss terms are \['squared_distance_anchor'"):
        bare.load(tmp_path / "td3.pt")
    assert "loss_terms" in td3.extra_state()


def test_a_bc_state_from_other_demonstrations_is_refused():
    term = BehaviorCloningTerm(DEMOS_CARTPOLE, coef=1.0, seed=0)
    other = BehaviorCloningTerm((DEMOS_CARTPOLE[0][:10], DEMOS_CARTPOLE[1][:10]), coef=1.0, seed=0)
    with pytest.raises(ValueError, match="drawn from 40 demonstration rows, this term has 10"):
        other.load_state_dict(term.state_dict())


# -- refusals --------------------------------------------------------------------------------------


def test_terms_that_do_not_fit_are_refused_naming_the_term_and_the_misfit():
    policy = cartpole_policy()
    actor = pendulum_actor()
    with pytest.raises(TypeError, match="KLAnchor 'kl_anchor': anchor_policy expected a StochasticPolicy"):
        KLAnchor(actor, coef=1.0)
    with pytest.raises(ValueError, match=r"KLAnchor: coef expected a finite value >= 0, got -1"):
        KLAnchor(policy, coef=-1)
    with pytest.raises(
        ValueError, match=r"SquaredDistanceAnchor: decay expected a value in \[0, 1\], got 1.5"
    ):
        SquaredDistanceAnchor(actor, coef=1.0, decay=1.5)
    with pytest.raises(
        TypeError, match="SquaredDistanceAnchor 'squared_distance_anchor': anchor_policy expected"
    ):
        SquaredDistanceAnchor(policy, coef=1.0)
    with pytest.raises(
        TypeError,
        match=r"KLAnchor 'kl_anchor': needs a learner whose loss context has \['distribution'\].*TD3",
    ):
        TD3(actor, loss_terms=[KLAnchor(policy, coef=1.0)])
    with pytest.raises(TypeError, match=r"SquaredDistanceAnchor .* \['actions', 'q_values'\].*PPO offers"):
        PPO(policy, loss_terms=[SquaredDistanceAnchor(actor, coef=1.0)])
    acrobot = gym.make("Acrobot-v1")
    other = CategoricalMLPPolicy(acrobot.observation_space, acrobot.action_space)
    with pytest.raises(ValueError, match="KLAnchor 'kl_anchor': anchor_policy.observation_space"):
        PPO(policy, loss_terms=[KLAnchor(other, coef=1.0)])
    torch.manual_seed(0)
    gauss = GaussianMLPPolicy(PENDULUM.observation_space, PENDULUM.action_space)
    tanh = TanhGaussianPolicy(PENDULUM.observation_space, PENDULUM.action_space)
    with pytest.raises(TypeError, match="no closed-form KL .* TanhGaussianPolicy .* GaussianMLPPolicy"):
        PPO(gauss, loss_terms=[KLAnchor(tanh, coef=1.0)])
    with pytest.raises(
        ValueError, match=r"demonstrations' observations expected shape \[N, 4\].*got \[40, 3\]"
    ):
        PPO(policy, loss_terms=[BehaviorCloningTerm(DEMOS_PENDULUM, coef=1.0, seed=0)])
    with pytest.raises(ValueError, match=r"demonstrations' actions expected indices \[N\] in \[0, 2\)"):
        PPO(
            policy,
            loss_terms=[BehaviorCloningTerm((DEMOS_CARTPOLE[0], DEMOS_CARTPOLE[1] + 2), coef=1, seed=0)],
        )
    with pytest.raises(TypeError, match="demonstrations expected an object with observations and actions"):
        BehaviorCloningTerm(np.zeros((3, 4)), coef=1.0, seed=0)
    with pytest.raises(ValueError, match="batch_size expected a positive integer, got 0"):
        BehaviorCloningTerm(DEMOS_CARTPOLE, coef=1.0, seed=0, batch_size=0)


def test_learners_refuse_bad_term_lists_and_bad_term_values():
    policy = cartpole_policy()
    with pytest.raises(TypeError, match=r"PPO: loss_terms\[1\] expected a LossTerm .*got str"):
        PPO(policy, loss_terms=[Constant(), "kl"])
    with pytest.raises(TypeError, match="PPO: loss_terms expected a sequence of LossTerm"):
        PPO(policy, loss_terms=Constant())
    with pytest.raises(ValueError, match=r"A2C: loss_terms expected distinct names .*\['constant'\]"):
        A2C(policy, loss_terms=[Constant(), Constant()])

    class Vector(LossTerm):
        name = "vector"

        def __call__(self, ctx):
            return torch.zeros(3)

    learner = A2C(policy, A2CConfig(n_steps=4), loss_terms=[Vector()])
    with pytest.raises(
        TypeError, match=r"A2C: loss term 'vector' \(Vector\) expected .* scalar .* got shape \[3\]"
    ):
        learner.learn("CartPole-v1", total_steps=4, progress=False)


def test_a_non_finite_term_refuses_the_update(monkeypatch):
    class NaN(LossTerm):
        name = "nan"

        def __call__(self, ctx):
            return ctx.distribution.logits.sum() * math.nan

    policy = cartpole_policy()
    learner = PPO(policy, PPOConfig(n_steps=64, batch_size=32, n_epochs=1), loss_terms=[NaN()])
    before = params(policy)
    with pytest.raises(mbpg.learners.NonFiniteUpdateError, match="PPO: non-finite"):
        learner.learn("CartPole-v1", total_steps=64, progress=False)
    assert torch.equal(params(policy), before)
