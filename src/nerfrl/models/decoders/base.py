"""What every decoder (objective) offers the training loop, the report and the stages.

A decoder says what it can do by class flags, and callers test the flag, never probe for a
method: a new decoder sets the flags it earns and implements the methods they promise.
"""

from __future__ import annotations

from typing import ClassVar

from torch import Tensor, nn

from nerfrl.models.data import Batch


class Decoder(nn.Module):
    """An objective that trains an encoder: `loss` (and `after_step`) always; the rest by flag.

    reconstructs: `reconstruct(z, cameras)` draws whole images (grids, the report's PSNR).
    renders_rays: `render_rays(z, origins, dirs, perturb)` draws any rays (the report's pixels).
    renders_objects: `render_objects(z, cameras)` draws each latent alone (grids, `render`).
    has_field: `query(points, z)` reads a density and colour field over the box `box()`
    (meshes, the report's geometry).
    """

    reconstructs: ClassVar[bool] = False
    renders_rays: ClassVar[bool] = False
    renders_objects: ClassVar[bool] = False
    has_field: ClassVar[bool] = False

    def loss(self, encoder: nn.Module, batch: Batch) -> tuple[Tensor, dict[str, float]]:
        """The training loss of `encoder` on `batch` and its scalar metrics."""
        raise NotImplementedError

    def after_step(self, encoder: nn.Module) -> None:
        """Called after every optimiser step (a momentum encoder moves here); default: nothing."""

    def reconstruct(self, z: Tensor, cameras: Tensor) -> Tensor:
        """z [B, m, k]; cameras [B, V, 3, 4] -> images [B, V, H, W, 3] in [0, 1]."""
        raise self._lacks("reconstructs")

    def render_rays(
        self, z: Tensor, origins: Tensor, dirs: Tensor, perturb: bool
    ) -> tuple[Tensor, Tensor]:
        """z [B, m, k]; origins, dirs [B, R, 3] -> colour [B, R, 3], opacity [B, m, R]."""
        raise self._lacks("renders_rays")

    def render_objects(self, z: Tensor, cameras: Tensor) -> Tensor:
        """Each latent rendered alone: [B, m, V, H, W, 3]."""
        raise self._lacks("renders_objects")

    def query(self, points: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """points [B, R, S, 3] world; z [B, m, k] -> sigma [B, m, R, S], rgb [B, m, R, S, 3]."""
        raise self._lacks("has_field")

    def box(self) -> tuple[Tensor, Tensor]:
        """The field's box: lo [3], hi [3] in world metres (nothing is rendered outside it)."""
        raise self._lacks("has_field")

    def _lacks(self, flag: str) -> NotImplementedError:
        return NotImplementedError(f"{type(self).__name__} has {flag} = False")
