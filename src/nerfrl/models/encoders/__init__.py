"""Encoders: posed multi-view images (+ masks) -> per-object (or global) latents [B, m', k].

`image` and `field` hold the encoders (`models.build.ENCODERS` names them), `config` the
pretrain fields that shape them. The package imports no torch, so the CLI reads `config` when it
starts.
"""
