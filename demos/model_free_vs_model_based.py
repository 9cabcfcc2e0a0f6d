"""Model-free (PPO, TD3) against model-based (PETS) and MPC on the known model, on Pendulum-v1.

    .venv/bin/python demos/model_free_vs_model_based.py --out runs/mf-vs-mb
    .venv/bin/python demos/model_free_vs_model_based.py --out runs/x --mb-budget 1000 --seeds 0

The same as ``mbpg mf-vs-mb``; writes curves.csv, summary.json and curves.png (real steps on a
symmetric-log axis) and prints steps to -300 per method and the ratio against PPO. See
:func:`pipelines.model_based.run_model_free_vs_model_based`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["mf-vs-mb", *sys.argv[1:]]))
