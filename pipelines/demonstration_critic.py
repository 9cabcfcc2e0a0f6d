"""A state-value critic fitted to demonstrations before RL takes over (``pretrain_critic`` of
:class:`pipelines.imitate_refine_config.ImitateRefineConfig`).

The targets are the demonstrations' discounted returns-to-go, bootstrapped at time limits (a
truncation is not a terminal state: Pardo, Tavakoli, Levdik & Kormushev 2018, ICML, "Time Limits in
Reinforcement Learning").
"""

from __future__ import annotations

import numpy as np
import torch

from imitation import Demonstrations
from mbpg.learners.critics import ValueNetwork

__all__ = ["demonstration_returns", "fit_critic_to_demonstrations"]


def demonstration_returns(
    demonstrations: Demonstrations, *, discount: float, bootstrap: np.ndarray | None = None
) -> np.ndarray:
    """Discounted returns-to-go of every transition: ``[M]``.

    ``G_t = r_t + discount G_{t+1}`` backwards through each episode, from 0 after a terminal state
    and from ``bootstrap[e]`` (``[E]``; zeros when None) after the last step of a truncated
    episode ``e``: a time limit is not a terminal state (Pardo et al. 2018).
    """
    if not 0.0 < discount <= 1.0:
        raise ValueError(f"discount: expected a value in (0, 1], got {discount!r}")
    E = demonstrations.num_episodes
    bootstrap = np.zeros(E) if bootstrap is None else np.asarray(bootstrap, dtype=np.float64)
    if bootstrap.shape != (E,):
        raise ValueError(f"bootstrap: expected shape ({E},), one value per episode, got {bootstrap.shape}")
    rewards = demonstrations.rewards
    starts, lengths = demonstrations.episode_starts, demonstrations.episode_lengths
    targets = np.zeros(len(demonstrations))
    for e in range(E):
        g = 0.0 if demonstrations.terminated[e] else float(bootstrap[e])
        for t in range(starts[e] + lengths[e] - 1, starts[e] - 1, -1):
            g = rewards[t] + discount * g
            targets[t] = g
    return targets


def fit_critic_to_demonstrations(
    critic: ValueNetwork,
    demonstrations: Demonstrations,
    *,
    discount: float,
    rounds: int = 3,
    epochs: int = 50,
    learning_rate: float = 1e-3,
    batch_size: int = 256,
    seed: int = 0,
) -> dict[str, float]:
    """Regress ``critic`` (in place) on the demonstrations' discounted returns-to-go.

    The targets are :func:`demonstration_returns`; a truncated episode bootstraps from the
    critic's value of its last observation (the demonstrations keep no final observation, so the
    last one stands in for it), which is why there are ``rounds``: each recomputes the targets
    with the critic fitted so far, then runs ``epochs`` of minibatch Adam on the squared error.
    Returns the final ``mse``, the targets' ``target_mean`` and the ``explained_variance``.
    """
    if not isinstance(demonstrations, Demonstrations):
        raise TypeError(f"demonstrations: expected Demonstrations, got {type(demonstrations).__name__}")
    for name, value in (("rounds", rounds), ("epochs", epochs), ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    dtype = next(critic.parameters()).dtype
    obs = torch.as_tensor(demonstrations.observations, dtype=dtype)
    last = torch.as_tensor(demonstrations.episode_starts + demonstrations.episode_lengths - 1)
    gen = torch.Generator().manual_seed(int(seed))
    optimizer = torch.optim.Adam(critic.parameters(), lr=learning_rate)
    M = len(demonstrations)
    for _ in range(rounds):
        with torch.no_grad():
            v_last = critic(obs[last]).double().numpy()
        targets = demonstration_returns(demonstrations, discount=discount, bootstrap=v_last)
        y = torch.as_tensor(targets, dtype=dtype)
        with torch.no_grad():
            # Returns of hundreds are far from a freshly initialised output (about 0): shift the
            # output bias by the mean error first, so Adam's small steps fit the shape, not the level.
            out_layer = [m for m in critic.net.modules() if isinstance(m, torch.nn.Linear)][-1]
            out_layer.bias += (y - critic(obs)).mean()
        for _ in range(epochs):
            perm = torch.randperm(M, generator=gen)
            for i in range(0, M, batch_size):
                idx = perm[i : i + batch_size]
                loss = ((critic(obs[idx]) - y[idx]) ** 2).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
    with torch.no_grad():
        pred = critic(obs).double().numpy()
    mse = float(np.mean((pred - targets) ** 2))
    return {
        "mse": mse,
        "target_mean": float(targets.mean()),
        "explained_variance": 1.0 - mse / (float(np.var(targets)) + 1e-12),
    }
