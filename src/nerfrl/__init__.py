"""nerfrl: reinforcement learning on state representations learned with NeRF supervision."""

import os

# Idle OpenMP threads sleep instead of spinning (set before torch loads; a user's value wins).
# Env workers, PPO and the encoder share few cores: spinning threads take cores from the
# processes beside them (an encoder batch ran far slower next to one other busy process), and
# sleeping ones cost nothing when alone.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
