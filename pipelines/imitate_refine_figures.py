"""The figures and claims of :func:`pipelines.imitate_refine.run_imitate_refine`: per seed, the steps
each RL arm needs to reach the expert's return and RL from scratch's final return, and the final
returns against the expert's and BC's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mbpg.experiment import Comparison
from pipelines.imitate_refine_config import BC_ALONE, BC_RL, SCRATCH, ImitateRefineConfig

__all__ = ["ImitateRefineResult", "SeedFigures", "summarize"]


@dataclass(frozen=True)
class SeedFigures:
    """One seed's figures. ``steps_*`` are a learner's environment steps (None: not within the
    budget; BC then RL's exclude the ``demo_steps`` of the demonstrations): ``steps_scratch`` and
    ``steps_refined`` to the expert's return (``threshold``), ``steps_refined_to_scratch_final`` to
    RL from scratch's final return (``scratch_target``). ``gain_over_expert`` and ``gain_over_bc``:
    BC then RL's final return over theirs, as ``(final - x) / |x|``; ``min_ratio``: the lowest
    evaluation after the hand-over over BC's, as ``(min - bc) / |bc|`` (-0.1: 10% below)."""

    seed: int
    expert_return: float
    bc_return: float
    scratch_final: float
    refined_final: float
    threshold: float
    steps_scratch: int | None
    steps_refined: int | None
    scratch_target: float
    steps_refined_to_scratch_final: int | None
    gain_over_expert: float
    gain_over_bc: float
    demo_steps: int
    min_after_handover: float
    min_ratio: float


@dataclass(frozen=True)
class ImitateRefineResult:
    """What :func:`run_imitate_refine` measured; ``paths`` of the CSV, PNG and JSON it wrote.

    Claims over every seed: ``faster``: BC then RL reached the expert's return in fewer steps than RL
    from scratch (a seed where scratch never reaches it counts if BC then RL does); ``no_collapse``:
    after the hand-over the return stayed within ``max_drop`` of BC's; ``beats_expert``: BC then RL
    ended at least ``margin`` above both the expert and BC alone; ``third_of_steps``: BC then RL
    reached RL from scratch's final return within a third of the budget.
    """

    env_id: str
    expert: str
    refiner: str
    budget: int
    seeds: tuple[SeedFigures, ...]
    faster: bool
    no_collapse: bool
    beats_expert: bool
    third_of_steps: bool
    comparison: Comparison = field(repr=False)
    paths: dict[str, Path] = field(default_factory=dict)
    config: ImitateRefineConfig = field(default_factory=ImitateRefineConfig)

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "expert": self.expert,
            "refiner": self.refiner,
            "budget": self.budget,
            "faster": self.faster,
            "no_collapse": self.no_collapse,
            "beats_expert": self.beats_expert,
            "third_of_steps": self.third_of_steps,
            "seeds": [dataclasses.asdict(s) for s in self.seeds],
            "config": dataclasses.asdict(self.config),
        }

    def table(self) -> str:
        """A plain-text table, one row per seed, and the claims."""

        def fmt(steps: int | None) -> str:
            return "never" if steps is None else f"{steps:,}"

        head = (
            f"{'seed':>4} {'expert':>8} {'BC':>8} {'scratch':>8} {'BC+RL':>8} {'vs expert':>9} "
            f"{'to expert: scratch':>18} {'BC+RL':>7} {'BC+RL to scratch final':>22} {'min/BC-1':>9}"
        )
        rows = [
            f"{s.seed:>4} {s.expert_return:>8.1f} {s.bc_return:>8.1f} {s.scratch_final:>8.1f} "
            f"{s.refined_final:>8.1f} {s.gain_over_expert:>+9.1%} {fmt(s.steps_scratch):>18} "
            f"{fmt(s.steps_refined):>7} {fmt(s.steps_refined_to_scratch_final):>22} {s.min_ratio:>+9.1%}"
            for s in self.seeds
        ]
        tail = (
            f"every seed: faster to the expert's return {self.faster}; no collapse {self.no_collapse}; "
            f"ends {self.config.margin:.0%} above expert and BC {self.beats_expert}; "
            f"scratch's final within a third of the budget {self.third_of_steps}"
        )
        return "\n".join([head, *rows, tail])


def _reach(value: float, tolerance: float) -> float:
    return value - tolerance * abs(value)


def _gain(final: float, reference: float) -> float:
    return (final - reference) / max(abs(reference), 1e-12)


def summarize(
    comparison: Comparison,
    config: ImitateRefineConfig,
    *,
    expert_returns: Mapping[int, float],
    demo_steps: Mapping[int, int],
    budget: int,
) -> tuple[tuple[SeedFigures, ...], dict[str, bool]]:
    """Per-seed figures from a comparison with the three RL/BC entries and the expert's return per
    seed; and the four claims over seeds (see :class:`ImitateRefineResult`)."""
    figures = []
    for seed, refined in comparison.curves[BC_RL].items():
        expert_return = float(expert_returns[seed])
        bc_return = float(comparison.curves[BC_ALONE][seed].return_mean[0])
        scratch = comparison.curves[SCRATCH][seed]
        threshold = _reach(expert_return, config.tolerance)
        scratch_final, refined_final = float(scratch.return_mean[-1]), float(refined.return_mean[-1])
        low = float(refined.return_mean.min())
        figures.append(
            SeedFigures(
                seed=seed,
                expert_return=expert_return,
                bc_return=bc_return,
                scratch_final=scratch_final,
                refined_final=refined_final,
                threshold=threshold,
                steps_scratch=scratch.steps_to(threshold),
                steps_refined=refined.steps_to(threshold),
                scratch_target=_reach(scratch_final, config.tolerance),
                steps_refined_to_scratch_final=refined.steps_to(_reach(scratch_final, config.tolerance)),
                gain_over_expert=_gain(refined_final, expert_return),
                gain_over_bc=_gain(refined_final, bc_return),
                demo_steps=int(demo_steps.get(seed, 0)),
                min_after_handover=low,
                min_ratio=_gain(low, bc_return),
            )
        )
    claims = {
        "faster": all(
            f.steps_refined is not None and (f.steps_scratch is None or f.steps_refined < f.steps_scratch)
            for f in figures
        ),
        "no_collapse": all(f.min_ratio >= -config.max_drop for f in figures),
        "beats_expert": all(
            f.gain_over_expert >= config.margin and f.gain_over_bc >= config.margin for f in figures
        ),
        "third_of_steps": all(
            f.steps_refined_to_scratch_final is not None and f.steps_refined_to_scratch_final <= budget / 3
            for f in figures
        ),
    }
    return tuple(figures), claims
