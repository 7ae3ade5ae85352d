"""nerfrl environments: multi-view, multi-shape MuJoCo tasks (mug on hook, pushing, door)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402

from nerfrl.envs.door import DoorEnv  # noqa: E402
from nerfrl.envs.door_parts import DoorPartsEnv  # noqa: E402
from nerfrl.envs.mug import MugEnv  # noqa: E402
from nerfrl.envs.push import PushEnv  # noqa: E402
from nerfrl.envs.scene import NerfrlEnv  # noqa: E402

ENVS: dict[str, type[NerfrlEnv]] = {
    "mug": MugEnv,
    "push": PushEnv,
    "door": DoorEnv,
    "door-parts": DoorPartsEnv,
}
GYM_IDS: dict[str, str] = {
    "mug": "nerfrl/Mug-v0",
    "push": "nerfrl/Push-v0",
    "door": "nerfrl/Door-v0",
    "door-parts": "nerfrl/DoorParts-v0",
}


def make(name: str, **kwargs) -> NerfrlEnv:
    """Build environment `name` (a key of ENVS) with the contract's keyword arguments."""
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; choose one of {sorted(ENVS)}")
    return ENVS[name](**kwargs)


for _name, _id in GYM_IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=ENVS[_name])
