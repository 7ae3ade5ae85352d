"""Typed JSON records that one stage writes and others read, with their one reader and writer."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class EncoderInfo:
    """encoder.json of a freeze artifact: the encoder's registry name and constructor keywords,
    the decoder that trained it, the input spec it expects (env, objects, views, res, cameras),
    the frozen epoch and the pretrain config. Older freezes lack the last fields."""

    encoder: str
    spec: dict[str, Any]
    decoder: str = ""
    kwargs: dict[str, Any] = field(default_factory=dict)
    method: str = ""
    checkpoint: int = 0
    dim: int = 0
    config: dict[str, Any] = field(default_factory=dict)

    FILE = "encoder.json"

    def write(self, directory: Path) -> None:
        (directory / self.FILE).write_text(json.dumps(asdict(self), indent=1))

    @classmethod
    def read(cls, directory: Path) -> EncoderInfo:
        raw = json.loads((Path(directory) / cls.FILE).read_text())
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in raw.items() if k in known})
