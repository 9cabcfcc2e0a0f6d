"""Model-free (PPO, TD3) against model-based (PETS, DynaPG, backprop through a model) and a planner on
the known model, on any task.

    .venv/bin/python demos/model_free_vs_model_based.py --out runs/mf-vs-mb      # Pendulum-v1
    .venv/bin/python demos/model_free_vs_model_based.py --out runs/ip --env InvertedPendulum-v5 \
        --entries mppi pets pets-learned-reward ppo td3

The same as ``mbpg mf-vs-mb``; writes curves.csv, summary.json and curves.png (real steps on a
symmetric-log axis) and prints the real steps each entry needs to the threshold and the ratio against
PPO. See :func:`pipelines.model_based.run_model_free_vs_model_based`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["mf-vs-mb", *sys.argv[1:]]))
