"""The env seeds of training, training-time evaluation and testing, kept disjoint. Light on
purpose (no imports), so that stage configs check their seeds without importing SB3 or torch."""

from __future__ import annotations

TRAIN_SEED_STRIDE = 1000
"""Training env j of run seed s starts from env seed TRAIN_SEED_STRIDE * s + j; hence a ppo
run has at most TRAIN_SEED_STRIDE envs, and its seed stays below
EVAL_SEED_BASE // TRAIN_SEED_STRIDE so that all training seeds stay below EVAL_SEED_BASE."""
EVAL_SEED_BASE = 10**6
"""Training-time evaluation episodes use env seeds EVAL_SEED_BASE + i; training seeds stay below."""
TEST_SEED_BASE = 2 * 10**6
"""The eval stage tests on other seeds than those that chose the best checkpoint: episode i of
eval seed s uses env seed TEST_SEED_BASE + TEST_SEED_STRIDE * s + i."""
TEST_SEED_STRIDE = 10_000
"""The test seeds of one eval seed to the next (see TEST_SEED_BASE)."""
MAX_PPO_SEED = EVAL_SEED_BASE // TRAIN_SEED_STRIDE
"""ppo seeds stay below this, so that their training env seeds stay below EVAL_SEED_BASE."""
