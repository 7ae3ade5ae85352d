"""Door with its handle as an object of its own: three latents (door panel, handle,
end-effector) where the paper has two (the door including its handle), so the handle gets its
own masks, its own share of the rays and its own place in the field."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from nerfrl.envs.door import DoorEnv


class DoorPartsEnv(DoorEnv):
    """DoorEnv with the handle in a body of its own, welded to the sliding door: the same
    physics, images, keypoints and state, the door's mask split into panel and handle."""

    objects: ClassVar[tuple[str, ...]] = ("door", "handle", "pusher")

    @staticmethod
    def probe_targets(state: np.ndarray, keypoints: np.ndarray) -> dict[str, dict[str, np.ndarray]]:
        """The door its opening, the handle its front face's centre, the pusher its position."""
        handle = keypoints[:, 0]
        return {"door": {"opening": state[:, 3]},
                "handle": {"x": handle[:, 0], "y": handle[:, 1], "z": handle[:, 2]},
                "pusher": {"x": state[:, 0], "y": state[:, 1], "z": state[:, 2]}}
