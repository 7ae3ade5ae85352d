"""Progress bars for long stages, always on stderr: stdout carries only results (the artifact id
is its last line), so `id=$(nerfrl ppo ...)` captures the id and a closed pipe cannot kill a run
halfway (a bar on stdout once crashed a 40-minute ppo run with a broken pipe)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import Progress


def progress_bar(*columns: Any, **kwargs: Any) -> Progress:
    """rich.progress.Progress on stderr."""
    return Progress(*columns, console=Console(stderr=True), **kwargs)
