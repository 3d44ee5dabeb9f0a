"""Progress of the long stages, in one style for every command (issue 20).

A `Reporter` shows, on a terminal (stderr), one rich bar per stage; when stderr is not a
terminal (a log, a pipe) one timed line when a stage starts, ``[   3.2 s] search 0/9``, and
only for a stage still running `every` seconds (10) after its last line one more line,
``[  13.4 s] search 4/9`` (a short stage is one line, a long one shows it is alive); and
nothing when it is made with ``show=False`` (``-q``). It takes both interfaces the stages use: the
edit's callback ``reporter(stage, done, total)`` (`done` of `total` steps finished) and rich's
``add_task(description, total=)`` / ``advance(task)`` (the renders).
"""
from __future__ import annotations

import atexit
import sys
import threading
import time

__all__ = ["Reporter"]


class Reporter:
    """Progress of stages on `stream` (stderr); `terminal` overrides ``stream.isatty()``.

    Use it as a context manager, or let it close its bars at exit. Its methods may be called
    from several threads (``mhvcsp demo`` shows the stages of a second process on a thread).
    """

    def __init__(self, show: bool = True, *, stream=None, terminal: bool | None = None,
                 every: float = 10.0, clock=time.perf_counter):
        self.show = bool(show)
        self.stream = stream if stream is not None else sys.stderr
        self.terminal = bool(self.stream.isatty()) if terminal is None else bool(terminal)
        self.every = float(every)
        self._clock = clock
        self._start = clock()
        self._tasks: list[list] = []        # [description, done, total, time of its last line]
        self._stages: dict[str, int] = {}   # stage name -> task of the callback interface
        self._bars = None
        self._bar_ids: list = []
        self._lock = threading.RLock()

    def __enter__(self) -> "Reporter":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def close(self) -> None:
        """Stop the bars (they stay on screen)."""
        if self._bars is not None:
            self._bars.stop()
            self._bars = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        """The edit's callback: `done` of `total` steps of `stage` finished."""
        with self._lock:
            self._step(stage, done, total)

    def _step(self, stage: str, done: int, total: int) -> None:
        task = self._stages.get(stage)
        if task is None or done < self._tasks[task][1]:   # a new stage, or the stage again
            task = self._stages[stage] = self._add(stage, total, done)
        self._update(task, done, total)

    def add_task(self, description: str, total: int | None = None, _at: int = 0, **_) -> int:
        """A new stage of `total` steps; returns its task id (rich's interface)."""
        with self._lock:
            return self._add(description, total, _at)

    def _add(self, description: str, total: int | None, _at: int) -> int:
        self._tasks.append([str(description), int(_at), int(total or 0), None])
        task = len(self._tasks) - 1
        if self.show and self.terminal:
            self._bar_ids.append(self._rich().add_task(str(description), total=total or None,
                                                       completed=_at))
        else:
            self._line(task)
        return task

    def advance(self, task: int, advance: int = 1) -> None:
        """`advance` more steps of `task` finished (rich's interface)."""
        with self._lock:
            entry = self._tasks[task]
            self._update(task, entry[1] + advance, entry[2])

    def update(self, task: int, done: int, total: int | None = None) -> None:
        with self._lock:
            self._update(task, done, total)

    def _update(self, task: int, done: int, total: int | None) -> None:
        entry = self._tasks[task]
        entry[1] = int(done)
        if total is not None:
            entry[2] = int(total)
        if not self.show:
            return
        if self.terminal:
            self._bars.update(self._bar_ids[task], completed=entry[1], total=entry[2] or None)
        else:
            self._line(task)

    def _line(self, task: int) -> None:
        if not self.show:
            return
        entry = self._tasks[task]
        name, done, total, last = entry
        now = self._clock()
        if last is not None and (now - last < self.every or done >= total):
            return   # shown at its start, and again only while it runs on
        entry[3] = now
        print(f"[{now - self._start:6.1f} s] {name} {done}/{total}", file=self.stream, flush=True)

    def _rich(self):
        if self._bars is None:
            from rich.console import Console
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress,
                                       TimeElapsedColumn, TimeRemainingColumn)

            self._bars = Progress("[progress.description]{task.description}", BarColumn(),
                                  MofNCompleteColumn(), TimeElapsedColumn(),
                                  TimeRemainingColumn(), transient=False,
                                  console=Console(file=self.stream, force_terminal=True))
            self._bars.start()
            atexit.register(self.close)
        return self._bars
