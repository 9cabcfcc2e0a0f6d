"""bench/halfcheetah_mf_vs_mb.py: the summary table (ratios, lower bounds) and a tiny run."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("mujoco")

_PATH = Path(__file__).resolve().parents[1] / "bench" / "halfcheetah_mf_vs_mb.py"
_spec = importlib.util.spec_from_file_location("halfcheetah_mf_vs_mb", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _row(method: str, seed: int, steps: int | None, real: int) -> dict:
    return {
        "method": method,
        "seed": seed,
        "steps_to_target": steps,
        "final_return": 600.0 if steps else 100.0,
        "best_return": 600.0,
        "real_steps": real,
        "budget": real,
        "target": 500.0,
        "full": True,
        "cpu_s_per_step": 0.1,
        "wall_s_per_step": 0.2,
    }


def test_summary_ratios_and_lower_bound():
    rows = [_row("PETS", s, 2000, 2000) for s in range(3)]
    rows += [_row("SAC", 0, 8000, 8000), _row("SAC", 1, 12000, 12000), _row("SAC", 2, None, 20000)]
    rows += [_row("PPO", s, None, 100_000) for s in range(3)]
    summary, text = bench.summarise(rows)
    pets = summary[0]
    assert pets["median_steps"] == 2000 and pets["reached"] == "3/3"
    # SAC: the median of 8000, 12000 and its unreached seed's 20000 steps, so a lower bound.
    assert pets["x_vs_SAC"] == pytest.approx(6.0) and pets["x_vs_SAC_is_lower_bound"]
    assert pets["x_vs_PPO"] == pytest.approx(50.0)
    assert summary[1]["x_vs_SAC"] is None  # no ratio for a model-free row
    assert ">6.0" in text and "x vs PPO" in text and "x vs TD3" not in text
    # Not reached within 4000 steps while PPO reached it at 40,000: at most 10x fewer.
    rows = [_row("PETS", 0, None, 4000), _row("PPO", 0, 40_000, 100_000)]
    summary, text = bench.summarise(rows)
    assert summary[0]["x_vs_PPO"] is None and summary[0]["x_vs_PPO_upper_bound"] == pytest.approx(10.0)
    assert "<10.0" in text


def test_tiny_run_and_merge(tmp_path):
    row, curve = bench.run(
        "SAC",
        0,
        budget=120,
        every=60,
        eval_episodes=1,
        target=1e9,
        episode_steps=60,
        overrides={"learning_starts": 60, "batch_size": 32},
    )
    assert row["real_steps"] == 120 and row["steps_to_target"] is None and len(curve) == 2
    assert row["cpu_s_per_step"] > 0
    bench.write_csv(tmp_path / "runs.csv", [row])
    bench.write_csv(tmp_path / "curves.csv", curve)
    assert bench.read_runs([tmp_path])[0]["real_steps"] == 120
    # Recounted from the curve at a target its returns reach (a full run can be recounted at any).
    low = min(c["return"] for c in curve) - 1.0
    assert bench.read_runs([tmp_path], low)[0]["steps_to_target"] == curve[0]["steps"]
    with pytest.raises(ValueError, match="name"):
        bench.run("nope", 0, budget=10, every=10)
