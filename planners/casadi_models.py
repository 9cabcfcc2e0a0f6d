"""Torch networks as casadi functions, so :class:`planners.MPC` can plan on a learned model.

* :func:`torch_mlp_to_casadi` — an ``nn.Sequential`` MLP on ``concat(x, u)``.
* :func:`ensemble_to_casadi` — the mean prediction of a fitted :class:`mbpg.models.EnsembleModel`
  (PETS' probabilistic ensemble, Chua et al. 2018), one member or the members' average.

Shapes: ``x [n, 1]``, ``u [m, 1]`` casadi columns (or numbers) in, the next state ``[n, 1]`` out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import casadi
import numpy as np
from torch import nn

__all__ = ["ensemble_to_casadi", "torch_mlp_to_casadi"]


def torch_mlp_to_casadi(module: nn.Module, *, residual: bool = False) -> Callable[[Any, Any], Any]:
    """A casadi function ``(x, u) -> next state`` from a torch MLP on ``concat(x, u)``.

    ``module`` is an ``nn.Sequential`` of ``nn.Linear`` layers and ``Tanh`` / ``ReLU`` / ``Sigmoid``
    / ``Identity`` activations; the weights are copied (as float64) when this is called, so a
    later training step does not change the returned function. ``residual=True`` predicts the
    state difference: ``x + module([x, u])``. Works on casadi ``SX``/``MX`` columns and numbers.
    """
    if not isinstance(module, nn.Sequential):
        raise TypeError(f"module: expected an nn.Sequential, got {type(module).__name__}")
    layers: list[tuple[str, Any]] = []
    for index, layer in enumerate(module):
        if isinstance(layer, nn.Linear):
            weight = casadi.DM(layer.weight.detach().cpu().double().numpy())
            bias = layer.bias.detach().cpu().double().numpy() if layer.bias is not None else None
            layers.append(("linear", (weight, None if bias is None else casadi.DM(bias))))
        elif isinstance(layer, (nn.Tanh, nn.ReLU, nn.Sigmoid, nn.Identity)):
            layers.append((type(layer).__name__, None))
        else:
            raise TypeError(
                f"module[{index}]: expected nn.Linear, nn.Tanh, nn.ReLU, nn.Sigmoid or nn.Identity, "
                f"got {type(layer).__name__}"
            )
    linears = [params for kind, params in layers if kind == "linear"]
    if not linears:
        raise ValueError("module: expected at least one nn.Linear layer, got none")
    in_dim = linears[0][0].shape[1]

    def mlp(x: Any, u: Any) -> Any:
        h = casadi.vertcat(x, u)
        if h.shape[0] != in_dim:
            raise ValueError(
                f"x, u: expected {in_dim} inputs in total for the first Linear layer, got {h.shape[0]}"
            )
        for kind, params in layers:
            if kind == "linear":
                weight, bias = params
                h = casadi.mtimes(weight, h) + (bias if bias is not None else 0)
            elif kind == "Tanh":
                h = casadi.tanh(h)
            elif kind == "ReLU":
                h = casadi.fmax(h, 0)
            elif kind == "Sigmoid":
                h = 1 / (1 + casadi.exp(-h))
        return x + h if residual else h

    return mlp


def ensemble_to_casadi(ensemble: Any, member: int | str = "mean") -> casadi.Function:
    """The mean prediction of a fitted :class:`mbpg.models.EnsembleModel` as a casadi Function.

    ``f(x [n, 1], u [m, 1]) -> x' [n, 1]``, with everything :meth:`EnsembleModel.step` does: inputs
    normalised by the ensemble's ``in_mean``/``in_std``, the members' SiLU layers, the mean half of
    the Gaussian head (the variance is left out: a planner on it plans on the mean), the output
    de-normalised by ``out_std``/``out_mean`` and added to ``x`` (the network predicts the state
    difference). ``member`` is a member index ``0 <= e < E`` or ``"mean"``, the average of the
    members' predictions (what ``EnsembleModel.step`` returns). The weights are copied as float64
    when this is called: later training does not change the function, and a float32 ensemble is
    matched to float32 rounding only. The Function is callable on ``SX``/``MX``/numbers, so it
    fits :class:`MPC`'s ``dynamics``.
    """
    from mbpg.models.learned import EnsembleModel

    if not isinstance(ensemble, EnsembleModel):
        raise TypeError(f"ensemble: expected an mbpg.models.EnsembleModel, got {type(ensemble).__name__}")
    if not bool(ensemble.fitted):
        raise ValueError("ensemble: not fitted (its normalisers are unset); call fit(transitions) first")
    E, n, m = ensemble.ensemble_size, ensemble.state_dim, ensemble.action_dim
    if isinstance(member, str):
        if member != "mean":
            raise ValueError(f"member: expected an index in [0, {E}) or 'mean', got {member!r}")
        members = list(range(E))
    elif isinstance(member, (int, np.integer)) and not isinstance(member, bool) and 0 <= member < E:
        members = [int(member)]
    else:
        raise ValueError(f"member: expected an index in [0, {E}) or 'mean', got {member!r}")

    def numpy(t: Any) -> np.ndarray:
        return t.detach().cpu().double().numpy()

    in_mean, in_std = numpy(ensemble.in_mean), numpy(ensemble.in_std)
    out_mean, out_std = numpy(ensemble.out_mean), numpy(ensemble.out_std)
    layers = [*ensemble.hidden, ensemble.head]
    x, u = casadi.SX.sym("x", n), casadi.SX.sym("u", m)
    z = (casadi.vertcat(x, u) - casadi.DM(in_mean)) / casadi.DM(in_std)
    total = 0
    for e in members:
        h = z
        for index, layer in enumerate(layers):
            # EnsembleLinear computes h @ W[e] + b[e] with W [E, in, out]: column form W[e]' h + b[e]'.
            h = casadi.mtimes(casadi.DM(numpy(layer.weight[e]).T), h) + casadi.DM(numpy(layer.bias[e, 0]))
            if index < len(layers) - 1:
                h = h / (1 + casadi.exp(-h))  # SiLU, x sigmoid(x)
        total = total + h[:n]
    delta = (total / len(members)) * casadi.DM(out_std) + casadi.DM(out_mean)
    return casadi.Function("ensemble_step", [x, u], [x + delta], ["x", "u"], ["next_x"])
