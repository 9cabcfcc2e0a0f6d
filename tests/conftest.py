"""Test-session settings."""

import torch

# Small networks on a 2-core machine: torch's default of one thread per core made a PPO run 15x
# slower under load; every job in the library pins itself, and so does the test session.
torch.set_num_threads(1)
