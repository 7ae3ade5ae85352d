"""Encoder/decoder models for state-representation learning, assembled from the registries.

The package itself imports no torch: the CLI reads the config groups (`models.config` and the
`config` module of `encoders` and `decoders`) when it starts. The builders live in
`models.build`; their names are importable from here too, and load torch on first use.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "AutoEncoder",
    "build_encoder",
    "build_model",
    "encoder_kwargs",
    "field_box",
    "validate",
]


def __getattr__(name: str) -> Any:
    """`from nerfrl.models import build_model` imports `models.build` (and torch) only then."""
    if name in __all__:
        return getattr(importlib.import_module("nerfrl.models.build"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
