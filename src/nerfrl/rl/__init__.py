"""RL on frozen latents: the encoding VecEnv wrapper, PPO wiring, evaluation and statistics."""
