"""Stopping a run cleanly: :func:`interruptible`, the body of both training loops (online
and offline).

While a loop runs (in the main thread) SIGINT (Ctrl-C), SIGTERM (what cluster schedulers
send: Slurm, Kubernetes, ``kill``) and SIGHUP (the terminal closed) only set a flag; the loop
finishes the step under way (environment step, updates, logs, an evaluation that is due),
writes a checkpoint that holds exactly the steps and updates applied, and stops: SIGINT
raises ``KeyboardInterrupt`` (as before), SIGTERM / SIGHUP end the process with status
``128 + signum`` (143 / 129, the shell's convention for "killed by that signal") through
``SystemExit``, so ``finally`` blocks and context managers still close the environments and
workers. A second Ctrl-C before the checkpoint starts stops at once without one (the last
periodic checkpoint stays); signals arriving while the checkpoint is written wait for it
(the write is atomic anyway). Signals that were ignored when the loop started (``nohup``
ignores SIGHUP) stay ignored, and the previous handlers come back when the loop ends.
SIGKILL cannot be caught: the run resumes from its last periodic checkpoint.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol

__all__ = ["STOP_SIGNALS", "interruptible"]

#: The signals a running loop turns into "checkpoint at the end of this step, then stop".
STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


class _StopSignals:
    """Turns :data:`STOP_SIGNALS` into a flag that the loop reads at each step boundary.

    See the module docstring for the behaviour. :meth:`install` does nothing outside the
    main thread (Python delivers signals there only) and leaves ignored signals ignored.
    """

    def __init__(self, checkpoint: Callable[[], None], path: Path | None = None, unit: str = "step") -> None:
        self.checkpoint, self.path, self.unit = checkpoint, path, unit
        self.signum: int | None = None
        self.writing = self.stopped = False
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        for sig in STOP_SIGNALS:
            try:
                if signal.getsignal(sig) == signal.SIG_IGN:
                    continue
                self._previous[sig] = signal.signal(sig, self._handle)
            except (ValueError, OSError):  # pragma: no cover - e.g. an embedded interpreter
                continue

    def restore(self) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
            os.write(2, (f"\n{signal.Signals(signum).name}: finishing this step, then a checkpoint and stop "
                         "(Ctrl-C again: stop at once, without a checkpoint)\n").encode())
        elif signum == signal.SIGINT and not self.writing:
            raise KeyboardInterrupt("second Ctrl-C: stopped without a checkpoint")

    def save(self) -> None:
        """Write the loop's checkpoint; stop signals arriving meanwhile only set the flag."""
        self.writing = True
        try:
            self.checkpoint()
        finally:
            self.writing = False

    def at_step_boundary(self, step: int) -> None:
        """When a stop signal came: checkpoint (signals wait meanwhile), then stop."""
        if self.signum is None:
            return
        self.save()
        self.writing = self.stopped = True  # the run is stopping: later signals change nothing
        name = signal.Signals(self.signum).name
        where = f" in {self.path}" if self.path is not None else ""
        os.write(2, f"{name}: stopped after a checkpoint at {self.unit} {step}{where}; continue with --resume\n".encode())
        if self.signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise SystemExit(128 + self.signum)

    def redeliver(self) -> None:
        """A signal that came after the last step boundary: raise it again under the
        restored handlers (the run has finished and checkpointed)."""
        if self.signum is not None and not self.stopped:
            signal.raise_signal(self.signum)


class _Closable(Protocol):
    """What :func:`interruptible` closes at the end: a :class:`RunLogger` or :class:`_Loggers`."""

    def close(self) -> None: ...


@contextmanager
def interruptible(checkpoint: Callable[[], None], bar: Any, logger: _Closable, path: Path | None = None,
                   unit: str = "step") -> Iterator[_StopSignals]:
    """The body of a training loop (shared by the online and offline loops): SIGINT,
    SIGTERM and SIGHUP handled as the module docstring says (the loop calls
    ``stop.at_step_boundary(...)`` at the end of each step), the previous handlers restored
    and the bar and the logger closed however it ends."""
    stop = _StopSignals(checkpoint, path, unit)
    stop.install()
    try:
        yield stop
    finally:
        stop.restore()
        if bar is not None:
            bar.close()
        logger.close()
    stop.redeliver()
