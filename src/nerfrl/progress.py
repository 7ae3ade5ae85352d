"""Progress for long stages, always on stderr: stdout carries only results (the artifact id is
its last line), so `id=$(nerfrl ppo ...)` captures the id and a closed pipe cannot kill a run
halfway (a bar on stdout once crashed a 40-minute ppo run with a broken pipe). On a terminal a
rich bar; anywhere else (a log file, CI, `nerfrl run` under nohup) a plain line every tenth of
the work or every minute, so `make demo > log` shows the run moving."""

from __future__ import annotations

import time
from typing import Any

from rich.console import Console
from rich.progress import Progress, TaskID

EVERY_FRACTION = 0.1
EVERY_SECONDS = 60.0


class LoggedProgress(Progress):
    """rich.progress.Progress that writes plain progress lines where stderr is no terminal."""

    def __init__(self, *columns: Any, disable: bool = False, **kwargs: Any) -> None:
        console = Console(stderr=True)
        self.plain = not disable and not console.is_terminal
        super().__init__(*columns, console=console, disable=disable or self.plain, **kwargs)
        self._logged: dict[TaskID, tuple[float, float]] = {}

    def update(self, task_id: TaskID, **kwargs: Any) -> None:
        super().update(task_id, **kwargs)
        if self.plain:
            self._log(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        if self.plain:
            self._log(task_id)

    def _log(self, task_id: TaskID) -> None:
        task = self._tasks[task_id]
        if not task.total:
            return
        now, done = time.monotonic(), min(task.completed / task.total, 1.0)
        at, last = self._logged.setdefault(task_id, (now, 0.0))
        if done - last >= EVERY_FRACTION - 1e-9 or now - at >= EVERY_SECONDS or (done == 1 > last):
            self._logged[task_id] = (now, done)
            elapsed = task.elapsed or 0.0
            line = f"{task.description}: {task.completed:.0f}/{task.total:.0f} ({100 * done:.0f}%)"
            self.console.print(f"{line}, {elapsed:.0f} s", highlight=False)


def progress_bar(*columns: Any, **kwargs: Any) -> LoggedProgress:
    """The progress display of long stages (see the module doc)."""
    return LoggedProgress(*columns, **kwargs)
