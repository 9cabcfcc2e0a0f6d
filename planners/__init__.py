"""Planners as policies: LQR, MPC and MCTS (see issue 4)."""
