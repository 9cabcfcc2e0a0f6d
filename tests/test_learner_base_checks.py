"""The learner base class: seed checks, non-finite rewards, the budget, load's config, the bounded
update log and the evaluation callback."""

import dataclasses
import inspect

import gymnasium as gym
import numpy as np
import pytest
import torch

import mbpg  # noqa: F401  (registers the environments)
from mbpg.checkpoint import load_checkpoint
from mbpg.learners import (
    A2C,
    DDPG,
    GPOMDP,
    PGPE,
    PPO,
    A2CConfig,
    DDPGConfig,
    LikelihoodRatioConfig,
    NonFiniteUpdateError,
    PGPEConfig,
    PPOConfig,
)
from mbpg.learners.base import EvalCallback, config_state
from mbpg.policies import (
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
)
from mbpg.rollout import Sampler
from tests.test_contracts import LEARNERS
from tests.test_input_checks import RewardAt

LQ = "mbpg/LinearQuadratic-v0"


def lq_policy():
    env = gym.make(LQ)
    return LinearGaussianPolicy(env.observation_space, env.action_space)


def gpomdp(seed=0, **kw):
    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", batch_episodes=4, seed=seed, **kw)
    return GPOMDP(lq_policy(), cfg)


def params(module):
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach().clone()


# -- seeds --------------------------------------------------------------------------------------


def _pendulum(cls):
    env = gym.make("Pendulum-v1")
    return cls(env.observation_space, env.action_space)


MAKERS = {
    "GPOMDP": lambda seed: GPOMDP(lq_policy(), LikelihoodRatioConfig(seed=seed)),
    "PPO": lambda seed: PPO(_pendulum(GaussianMLPPolicy), PPOConfig(seed=seed)),
    "A2C": lambda seed: A2C(_pendulum(GaussianMLPPolicy), A2CConfig(seed=seed)),
    "DDPG": lambda seed: DDPG(_pendulum(DeterministicMLPPolicy), DDPGConfig(seed=seed)),
    "PGPE": lambda seed: PGPE(
        LinearFeedbackPolicy(gym.make(LQ).observation_space, gym.make(LQ).action_space), PGPEConfig(seed=seed)
    ),
}
CONFIG_NAMES = {
    "GPOMDP": "LikelihoodRatioConfig",
    "PPO": "PPOConfig",
    "A2C": "A2CConfig",
    "DDPG": "DDPGConfig",
    "PGPE": "PGPEConfig",
}


@pytest.mark.parametrize("name", sorted(MAKERS))
@pytest.mark.parametrize("seed", [-1, 1.5, "a", 2**70, 2**32, True, None])
def test_a_bad_seed_is_refused_at_construction_naming_the_config_field(name, seed):
    message = rf"{CONFIG_NAMES[name]}\.seed: expected an integer in \[0, 2\*\*32 - 1\], got {seed!r}"
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        MAKERS[name](seed)


@pytest.mark.parametrize("seed", [0, 2**32 - 1, np.int64(7)])
def test_seeds_in_range_are_taken(seed):
    assert gpomdp(seed=seed).config.seed == seed


# -- non-finite rewards in learning -------------------------------------------------------------


@pytest.mark.parametrize("kind", ["episodes", "steps"])
def test_a_nan_reward_is_refused_naming_the_reward_before_any_update(kind):
    env = RewardAt(gym.make(LQ), at=7, value=np.nan)
    if kind == "episodes":
        learner = gpomdp()
    else:
        learner = A2C(GaussianMLPPolicy(env.observation_space, env.action_space), A2CConfig(n_steps=5))
    before = params(learner.policy)
    message = r"non-finite reward from the environment at iteration \d+: nan at vector step \d+ of the batch"
    with pytest.raises(NonFiniteUpdateError, match=message):
        learner.learn(env, total_steps=200, progress=False)
    if kind == "episodes":  # the first batch holds the NaN: nothing was updated
        assert torch.equal(params(learner.policy), before) and learner.iteration == 0


# -- the budget ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_learn_stops_at_the_budget_or_says_how_far_it_went(name, monkeypatch):
    modes = set()
    original = Sampler.sample

    def sample(self, policy, *, steps=None, episodes=None, deterministic=False):
        modes.add("steps" if steps is not None else "episodes")
        return original(self, policy, steps=steps, episodes=episodes, deterministic=deterministic)

    monkeypatch.setattr(Sampler, "sample", sample)
    env = gym.make(LQ)
    learner = LEARNERS[name](env, 0)
    budget = 137
    result = learner.learn(env, total_steps=budget, progress=False)
    assert result.total_steps == learner.total_steps == result.updates[-1].steps
    if modes == {"steps"} and learner.config.num_envs == 1:
        assert result.total_steps == budget
    else:
        assert result.total_steps >= budget


def test_several_environments_stop_within_one_vector_step_of_the_budget():
    env = gym.make("Pendulum-v1")
    learner = PPO(
        GaussianMLPPolicy(env.observation_space, env.action_space), PPOConfig(n_steps=32, num_envs=3)
    )
    result = learner.learn("Pendulum-v1", total_steps=100, progress=False)
    assert result.total_steps == 102  # 34 vector steps of 3
    assert [u.steps for u in result.updates] == [96, 102]


# -- load and the config ------------------------------------------------------------------------


def test_load_refuses_another_config_naming_the_fields_and_changes_nothing(tmp_path):
    a = gpomdp(seed=0)
    a.learn(gym.make(LQ), total_steps=400, progress=False)
    path = a.save(tmp_path / "a.pt")
    b = GPOMDP(
        lq_policy(),
        LikelihoodRatioConfig(learning_rate=0.01, optimizer="adam", batch_episodes=4, seed=5),
    )
    before = params(b.policy)
    message = r"learning_rate: checkpoint 0\.05, this learner 0\.01; seed: checkpoint 0, this learner 5"
    with pytest.raises(ValueError, match=message):
        b.load(path)
    assert torch.equal(params(b.policy), before) and b.total_steps == 0 and b.config.seed == 5
    with pytest.raises(ValueError, match=r"config: expected one of \('check', 'checkpoint', 'current'\)"):
        b.load(path, config="mine")
    # The same config loads as before.
    same = gpomdp(seed=0)
    same.load(path)
    assert torch.equal(params(same.policy), params(a.policy)) and same.total_steps == a.total_steps


def test_load_takes_the_checkpoints_config_or_keeps_the_current_one_when_asked(tmp_path):
    a = gpomdp(seed=0)
    a.learn(gym.make(LQ), total_steps=400, progress=False)
    path = a.save(tmp_path / "a.pt")
    taking = gpomdp(seed=5)
    taking.load(path, config="checkpoint")
    assert taking.config == a.config and torch.equal(params(taking.policy), params(a.policy))
    keeping = gpomdp(seed=5)
    keeping.load(path, config="current")
    assert keeping.config.seed == 5 and torch.equal(params(keeping.policy), params(a.policy))
    assert keeping.total_steps == a.total_steps


# -- the update log -----------------------------------------------------------------------------


def test_the_update_log_is_bounded_and_the_counters_and_curve_stay_whole(tmp_path):
    learner = gpomdp()
    learner.max_update_records = 3
    result = learner.learn(
        gym.make(LQ), total_steps=50 * 4 * 10, progress=False, checkpoint_dir=tmp_path, checkpoint_every=2
    )
    assert learner.iteration == 10 and [u.iteration for u in result.updates] == [8, 9, 10]
    assert len(result.curve) == 10 and result.curve.steps[-1] == result.total_steps == 2000
    assert result.total_episodes == 40
    assert len(load_checkpoint(tmp_path / "latest.pt")["run"]["updates"]) == 3
    # A resumed run ends with the same log as the uninterrupted one.
    again = gpomdp()
    again.max_update_records = 3
    resumed = again.learn(
        gym.make(LQ),
        total_steps=2000,
        progress=False,
        checkpoint_dir=tmp_path,
        checkpoint_every=2,
        resume=True,
    )
    assert [u.iteration for u in resumed.updates] == [8, 9, 10]


def test_the_default_log_keeps_every_update_of_a_short_run():
    result = gpomdp().learn(gym.make(LQ), total_steps=50 * 4 * 5, progress=False)
    assert [u.iteration for u in result.updates] == [1, 2, 3, 4, 5]


# -- the evaluation callback --------------------------------------------------------------------


def test_eval_callback_evaluates_every_so_many_steps_and_at_the_end():
    learner = gpomdp()
    ev = EvalCallback(gym.make(LQ), every=500, episodes=3, label="gpomdp")
    result = learner.learn(gym.make(LQ), total_steps=1900, progress=False, callback=ev)
    # Updates of 200 steps: evaluations at the first update past 500, 1000, 1500, and the last.
    assert ev.curve.steps.tolist() == [600, 1000, 1600, 2000] == [600, 1000, 1600, result.total_steps]
    assert ev.curve.label == "gpomdp" and np.all(np.isfinite(ev.curve.return_mean))
    from mbpg.rollout import evaluate

    final = evaluate(learner.policy, gym.make(LQ), episodes=3, seed=0)
    assert ev.curve.return_mean[-1] == final.mean


def test_eval_callback_can_stop_training_and_refuses_the_training_env():
    learner = gpomdp()
    ev = EvalCallback(LQ, every=200, episodes=2, stop_at=-np.inf)
    result = learner.learn(gym.make(LQ), total_steps=2000, progress=False, callback=ev)
    assert result.stopped_early and learner.total_steps == 200 and len(ev.curve) == 1
    env = gym.make(LQ)
    with pytest.raises(ValueError, match="EvalCallback.eval_env: expected an environment other than"):
        gpomdp().learn(env, total_steps=200, progress=False, callback=EvalCallback(env, every=100))
    with pytest.raises(ValueError, match=r"EvalCallback\.every: expected an integer >= 1, got 0"):
        EvalCallback(LQ, every=0)


def test_eval_callback_state_travels_in_checkpoints(tmp_path):
    def run(**kw):
        ev = EvalCallback(gym.make(LQ), every=400, episodes=2)
        gpomdp().learn(gym.make(LQ), total_steps=1600, progress=False, callback=ev, checkpoint_every=2, **kw)
        return ev

    whole = run()
    written = run(checkpoint_dir=tmp_path)
    (tmp_path / "latest.pt").unlink()  # resume from previous.pt, two updates before the end
    with pytest.warns(RuntimeWarning, match="previous.pt"):
        resumed = run(checkpoint_dir=tmp_path, resume=True)
    for ev in (written, resumed):
        assert ev.curve.steps.tolist() == whole.curve.steps.tolist() == [400, 800, 1200, 1600]
        assert ev.curve.return_mean.tolist() == whole.curve.return_mean.tolist()


@dataclasses.dataclass(frozen=True)
class _SubConfig:
    alpha: float = 1.0


class _WithSubConfig(GPOMDP):
    """GPOMDP keeping a further config in its extra state, as DynaPG keeps its inner learner's."""

    def __init__(self, alpha, seed=0):
        super().__init__(lq_policy(), LikelihoodRatioConfig(batch_episodes=4, seed=seed))
        self.sub = _SubConfig(alpha)

    def extra_state(self):
        return {**super().extra_state(), "sub": config_state(self.sub)}

    def load_extra_state(self, state):
        super().load_extra_state(state)
        self.sub = self.restored_config(self.sub, state["sub"], name="sub")


def test_a_config_kept_in_the_extra_state_follows_the_load_option(tmp_path):
    a = _WithSubConfig(alpha=2.0)
    path = a.save(tmp_path / "a.pt")
    b = _WithSubConfig(alpha=3.0, seed=4)
    with pytest.raises(ValueError, match=r"seed: checkpoint 0, this learner 4; sub\.alpha: checkpoint 2\.0"):
        b.load(path)
    assert b.sub.alpha == 3.0 and b.config.seed == 4
    b.load(path, config="current")
    assert b.sub.alpha == 3.0 and b.config.seed == 4
    b.load(path, config="checkpoint")
    assert b.sub.alpha == 2.0 and b.config.seed == 0
    _WithSubConfig(alpha=2.0).load(path)  # the same configs load


# -- default configs ------------------------------------------------------------------------------


def _learner_classes():
    import mbpg.learners as learners
    from mbpg.learners.base import BatchLearner

    return sorted(
        (
            cls
            for cls in vars(learners).values()
            if isinstance(cls, type) and issubclass(cls, BatchLearner) and cls.config_class is not None
        ),
        key=lambda c: c.__name__,
    )


def test_every_learner_names_its_config_class_and_builds_its_default():
    classes = _learner_classes()
    assert len(classes) >= 20
    for cls in classes:
        cfg = cls.default_config()
        assert type(cfg) is cls.config_class
        assert cls.checked_config(None) == cfg
        assert cls.checked_config(cfg) is cfg


@pytest.mark.parametrize("cls", _learner_classes(), ids=lambda c: c.__name__)
def test_a_config_of_another_class_is_refused_naming_config_and_both_classes(cls):
    wrong = A2CConfig() if cls.config_class is not A2CConfig else PPOConfig()
    expected, given = cls.config_class.__name__, type(wrong).__name__
    pattern = rf"{cls.__name__}: config: expected a {expected} .* got a {given}"

    required = {  # the other arguments without a default (spaces, a reward function): None will do
        n: None
        for n, p in inspect.signature(cls).parameters.items()
        if n != "config" and p.default is p.empty
    }
    with pytest.raises(TypeError, match=pattern):
        cls(config=wrong, **required)


def test_none_builds_the_default_config_in_the_constructor():
    assert GPOMDP(lq_policy()).config == LikelihoodRatioConfig()
    assert PGPE(LinearFeedbackPolicy(gym.make(LQ).observation_space, gym.make(LQ).action_space)).config == (
        PGPEConfig()
    )
