"""Policies: linear and neural, stochastic (``distribution(obs)``) and deterministic (``forward``).

Every class is constructed as ``Cls(observation_space, action_space, *, options)`` and meets the
contracts of :mod:`mbpg.interfaces`: ``act`` on numpy observations (one in, one out; a batch in, a
batch out), and torch methods on ``[B, obs_dim]`` batches for learners.

=========================  ===========================  ==========================  =========
class                      kind                         action space                dtype
=========================  ===========================  ==========================  =========
LinearGaussianPolicy       stochastic, N(W phi, s^2)    Box                         float64
SoftmaxPolicy              stochastic, softmax(theta f) Discrete                    float64
GaussianMLPPolicy          stochastic, N(mlp, s^2)      Box                         float32
CategoricalMLPPolicy       stochastic, softmax(mlp)     Discrete                    float32
TanhGaussianPolicy         stochastic, tanh-squashed    Box, finite bounds          float32
DeterministicMLPPolicy     deterministic, mlp (+ tanh)  Box                         float32
LinearFeedbackPolicy       deterministic, -K(x - x_ref) Box                         float64
LinearThresholdPolicy      deterministic, w's + b > 0   Discrete(2)                 float64
=========================  ===========================  ==========================  =========

``save_policy(policy, path)`` writes a policy to a file and ``load_policy(path)`` rebuilds it,
normaliser included, without the caller constructing it first (:mod:`mbpg.policies.files`).
"""

from mbpg.policies.files import POLICY_CLASSES, PolicyFileError, load_policy, save_policy
from mbpg.policies.linear import (
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    LinearThresholdPolicy,
    SoftmaxPolicy,
)
from mbpg.policies.mlp import CategoricalMLPPolicy, DeterministicMLPPolicy, GaussianMLPPolicy
from mbpg.policies.tanh import TanhGaussianPolicy, TanhNormal

__all__ = [
    "CategoricalMLPPolicy",
    "DeterministicMLPPolicy",
    "GaussianMLPPolicy",
    "LinearFeedbackPolicy",
    "LinearGaussianPolicy",
    "LinearThresholdPolicy",
    "POLICY_CLASSES",
    "PolicyFileError",
    "SoftmaxPolicy",
    "TanhGaussianPolicy",
    "TanhNormal",
    "load_policy",
    "save_policy",
]
