"""Vanilla (GPOMDP) against natural (NAC) policy gradients on the scalar LQ and two-state MDPs.

    .venv/bin/python demos/vanilla_natural.py --out runs/vanilla-natural
    .venv/bin/python demos/vanilla_natural.py --out runs/x --iterations 10 --seeds 0

The same as ``mbpg vanilla-natural``; writes curves.csv (exact return and exploration after every
iteration of every seed), summary.json and curves.png. See
:func:`pipelines.vanilla_natural.run_vanilla_vs_natural`.
"""

import sys

from pipelines.cli import main

if __name__ == "__main__":
    sys.exit(main(["vanilla-natural", *sys.argv[1:]]))
