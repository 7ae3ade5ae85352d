"""Door with its handle as an object of its own: three latents (door panel, handle,
end-effector) where the paper has two (the door including its handle), so the handle gets its
own masks, its own share of the rays and its own place in the field."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from nerfrl.envs.door import DoorEnv


class DoorPartsEnv(DoorEnv):
    """DoorEnv with the handle in a body of its own, welded to the sliding door: the same
    physics, images, keypoints, state and held-out shapes, the door's mask split into panel and
    handle."""

    objects: ClassVar[tuple[str, ...]] = ("door", "handle", "pusher")

    @staticmethod
    def probe_targets(state: np.ndarray, keypoints: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """door's targets, the handle's moved from the door's latent to its own."""
        targets = DoorEnv.probe_targets(state, keypoints)
        door = targets["door"]
        return {
            "door": {"opening": door["opening"]},
            "handle": {axis: door[f"handle_{axis}"] for axis in "xyz"},
            "pusher": targets["pusher"],
        }
