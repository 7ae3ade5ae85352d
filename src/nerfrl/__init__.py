"""nerfrl: reinforcement learning on state representations learned with NeRF supervision."""

__version__ = "0.1.0"
