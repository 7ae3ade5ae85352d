"""nerfrl: reinforcement learning on state representations learned with NeRF supervision."""

import os

# Idle OpenMP threads sleep instead of spinning (set before torch loads; a user's value wins).
# Env workers, PPO and the encoder share few cores; with spinning threads an encoder batch took
# 53 ms instead of 20 ms on 2 cores next to one other busy process, and no slower when alone.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
