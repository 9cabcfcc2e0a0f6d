"""AlphaGo's pipeline on a small Connect Four board: SL policy, RL policy, value network, PUCT search.

    .venv/bin/python demos/alphago.py --out runs/alphago            # the default budget (about 20 minutes)
    .venv/bin/python demos/alphago.py --out runs/alphago --quick    # a few minutes
    .venv/bin/python demos/alphago.py --out runs/ag --seeds 0 1 2   # three seeds as jobs in a process pool

The same as ``mbpg alphago``; writes win_rates.csv, curves.csv, config.csv, networks.pt and alphago.png
into the folder given. See :func:`pipelines.alphago.run_alphago`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["alphago", *sys.argv[1:]]))
