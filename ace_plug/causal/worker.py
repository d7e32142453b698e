"""Background process that runs slow causal fits (DirectLiNGAM, DAGMA) off the training loop.

The worker is a fresh Python interpreter (``subprocess`` running ``sys.executable``), not
a ``fork`` of the trainer: forking a process that holds torch / OpenMP threads can
deadlock, and unlike ``multiprocessing``'s "spawn" and "forkserver" contexts a fresh
interpreter does not re-import the user's ``__main__`` script, so no
``if __name__ == "__main__":`` guard is needed (and estimators defined there cannot be
sent). Jobs and results travel as pickles over the child's stdin/stdout; the child's own
stdout is redirected to stderr so that a library printing cannot corrupt the channel.
Each job's payload is pickled to bytes before anything is written, and unpickled from
those bytes in the child, so a payload that cannot be pickled (or unpickled there) fails
that job alone (``"estimator-failed"``) and leaves the channel and the child intact.

A :class:`FitWorker` is a transient handle: pickling or deep-copying one gives a fresh,
idle worker with the same settings (the process, its pipes and threads are not copied).

One job runs at a time. Sending the snapshot and waiting for the reply happen in a
daemon thread, so :meth:`FitWorker.submit` returns at once. The child runs with one
BLAS / OpenMP thread and a lower scheduling priority (``os.nice``) so that it competes
as little as possible with the stepping loop; it exits when its stdin closes or when its
parent dies. :meth:`FitWorker.close` (also run at interpreter exit) ends it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import pickle
import queue
import subprocess
import sys
import threading
import time
import traceback
import weakref
from typing import Any, cast

__all__ = ["FitWorker", "WorkerOutcome"]

_log = logging.getLogger("ace_plug.causal")

# SIGINT and SIGHUP are ignored first thing: a terminal's Ctrl-C (or hang-up) reaches the
# whole foreground process group, and the trainer, which handles them by finishing its
# step and checkpointing, decides when the worker ends (stdin closed, or parent gone).
_BOOT = (
    "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "hasattr(signal, 'SIGHUP') and signal.signal(signal.SIGHUP, signal.SIG_IGN); "
    "import json, os, sys; "
    "sys.path[:0] = json.loads(os.environ.pop('ACE_PLUG_WORKER_SYS_PATH', '[]')); "
    "from ace_plug.causal.worker import _child_main; _child_main()"
)


@dataclasses.dataclass(frozen=True)
class WorkerOutcome:
    """What a finished job produced: ``fit`` on success, else ``reason`` and ``message``.

    ``reason`` is a :class:`~ace_plug.causal.CausalFitError` reason, or
    ``"worker-crashed"`` (the process died) or ``"timeout"`` (it was killed after
    ``timeout`` seconds).
    """

    job_id: int
    fit: Any = None
    reason: str | None = None
    message: str = ""
    seconds: float = 0.0


def _shutdown(proc: subprocess.Popen[bytes], grace: float) -> None:
    """Close the child's stdin (it exits), then terminate / kill it if it lingers."""
    if proc.poll() is not None:
        return
    try:
        if proc.stdin is not None:
            proc.stdin.close()
    except OSError:
        pass
    try:
        proc.wait(timeout=grace)
        return
    except subprocess.TimeoutExpired:
        pass
    proc.terminate()
    try:
        proc.wait(timeout=2.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5.0)


class FitWorker:
    """A long-lived child interpreter running :func:`fit_action_effects` jobs.

    Args:
        timeout: seconds a job may take (including the child's start on the first job)
            before the child is killed and the job reported as ``"timeout"``.
        threads: BLAS / OpenMP threads in the child.
        nice: niceness added to the child (POSIX), so it yields CPU to the trainer.
    """

    def __init__(self, timeout: float = 600.0, threads: int = 1, nice: int = 10) -> None:
        self.timeout = float(timeout)
        self.threads = int(threads)
        self.nice = int(nice)
        self._proc: subprocess.Popen[bytes] | None = None
        self._finalizer: weakref.finalize[..., FitWorker] | None = None
        self._results: queue.Queue[WorkerOutcome] = queue.Queue()
        self._job: tuple[int, float] | None = None  # (job id, submit time)

    def __getstate__(self) -> dict[str, Any]:
        """Only the settings: a copy is a fresh worker that starts its process lazily."""
        return {"timeout": self.timeout, "threads": self.threads, "nice": self.nice}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state)  # type: ignore[misc]

    @property
    def pid(self) -> int | None:
        """The child's process id, or None when no child runs."""
        return self._proc.pid if self._proc is not None and self._proc.poll() is None else None

    @property
    def busy(self) -> bool:
        """A job was submitted and its outcome not yet collected by :meth:`poll`."""
        return self._job is not None

    def _start(self) -> subprocess.Popen[bytes]:
        env = dict(os.environ)
        env["ACE_PLUG_WORKER_SYS_PATH"] = json.dumps([p for p in sys.path if isinstance(p, str)])
        env["ACE_PLUG_WORKER_NICE"] = str(self.nice)
        env["ACE_PLUG_WORKER_PARENT"] = str(os.getpid())
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(self.threads)
        proc = subprocess.Popen(
            [sys.executable, "-c", _BOOT], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env
        )
        self._finalizer = weakref.finalize(self, _shutdown, proc, 1.0)
        _log.debug("started causal-fit worker pid %d", proc.pid)
        return proc

    def submit(self, job_id: int, payload: dict[str, Any]) -> None:
        """Send one job (keyword arguments of ``fit_action_effects``); returns at once.

        Raises:
            RuntimeError: if a job is still in flight.
        """
        if self._job is not None:
            raise RuntimeError("a causal fit is already running in the worker")
        if self._proc is None or self._proc.poll() is not None:
            self._proc = self._start()
        self._job = (job_id, time.monotonic())
        thread = threading.Thread(
            target=self._exchange, args=(self._proc, job_id, payload), daemon=True,
            name="ace-plug-causal-fit",
        )
        thread.start()

    def _exchange(self, proc: subprocess.Popen[bytes], job_id: int, payload: dict[str, Any]) -> None:
        start = time.monotonic()
        try:
            blob = pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL)
        except Exception as exc:  # e.g. a lambda estimator: this job fails, the child is fine
            self._results.put(WorkerOutcome(
                job_id, reason="estimator-failed",
                message=f"cannot send the job to the worker process ({type(exc).__name__}: {exc}); "
                "define the estimator and its options at module level or use background=False",
                seconds=time.monotonic() - start,
            ))
            return
        try:
            assert proc.stdin is not None and proc.stdout is not None
            pickle.dump((job_id, blob), proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            proc.stdin.flush()
            # the child's _run_job reply: (fit, reason, message)
            reply = cast("tuple[Any, str | None, str]", pickle.load(proc.stdout))
            outcome = WorkerOutcome(job_id, *reply, seconds=time.monotonic() - start)
        except Exception as exc:  # EOF, broken pipe: the child died or was killed
            code = proc.poll()
            outcome = WorkerOutcome(
                job_id,
                reason="worker-crashed",
                message=f"causal-fit worker died (exit code {code}): {type(exc).__name__}: {exc}",
                seconds=time.monotonic() - start,
            )
        self._results.put(outcome)

    def _collect(self, job_id: int, block: float | None) -> WorkerOutcome | None:
        """The outcome of ``job_id``, discarding stale ones of jobs given up before."""
        deadline = None if block is None else time.monotonic() + block
        while True:
            try:
                if deadline is None:
                    outcome = self._results.get_nowait()
                else:
                    outcome = self._results.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return None
            if outcome.job_id == job_id:
                return outcome

    def poll(self) -> WorkerOutcome | None:
        """The outcome of the job in flight if it has finished (or timed out), else None."""
        if self._job is None:
            return None
        job_id, submitted = self._job
        outcome = self._collect(job_id, None)
        if outcome is None:
            if time.monotonic() - submitted <= self.timeout:
                return None
            self._kill()
            outcome = self._collect(job_id, 10.0) or WorkerOutcome(job_id)
            outcome = dataclasses.replace(
                outcome, fit=None, reason="timeout",
                message=f"causal fit took longer than {self.timeout:g} s; worker killed",
            )
        if outcome.reason == "worker-crashed" and self._proc is not None:
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
            self._proc = None
        self._job = None
        return outcome

    def wait(self, timeout: float | None = None) -> WorkerOutcome | None:
        """Block until the job in flight finishes (or ``timeout`` seconds pass)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._job is not None:
            outcome = self.poll()
            if outcome is not None or self._job is None:
                return outcome
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(0.01)
        return None

    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(timeout=5.0)
        self._proc = None

    def close(self) -> None:
        """End the child (at once if a job is running) and forget any job in flight."""
        if self._proc is not None:
            if self._job is not None:
                self._kill()
            elif self._finalizer is not None:
                self._finalizer()
            self._proc = None
        self._job = None


# ------------------------------------------------------------------------------- child


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:  # the trainer died: we were re-parented
            os._exit(0)
        time.sleep(1.0)


def _child_main() -> None:
    """Entry point of the worker process: run jobs from stdin until EOF."""
    import warnings

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed goes to stderr, not into the result channel
    warnings.simplefilter("ignore")
    try:
        os.nice(int(os.environ.get("ACE_PLUG_WORKER_NICE", "0")))
    except (AttributeError, OSError):
        pass
    parent = int(os.environ.get("ACE_PLUG_WORKER_PARENT", "0"))
    if parent and hasattr(os, "getppid"):
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    from ace_plug.causal.estimators import CausalFitError, fit_action_effects

    inp = sys.stdin.buffer
    while True:
        try:
            _job_id, blob = pickle.load(inp)
        except (EOFError, OSError, pickle.UnpicklingError):
            return
        try:
            payload = pickle.loads(blob)
        except BaseException as exc:  # e.g. the estimator's module is not importable here
            reply: tuple[Any, ...] = (
                None, "estimator-failed",
                f"the worker process could not load the job ({type(exc).__name__}: {exc}); "
                "define the estimator at module level or use background=False",
            )
        else:
            reply = _run_job(payload, fit_action_effects, CausalFitError)
        try:
            pickle.dump(reply, out, protocol=pickle.HIGHEST_PROTOCOL)
            out.flush()
        except (OSError, pickle.PicklingError):
            return


def _run_job(payload: dict[str, Any], fit: Any, error: type[Exception]) -> tuple[Any, ...]:
    """One job's reply ``(fit, reason, message)``; never raises."""
    try:
        return (fit(**payload), None, "")
    except error as exc:
        return (None, getattr(exc, "reason", "estimator-failed"), str(exc))
    except BaseException as exc:  # report anything, keep serving
        return (None, "estimator-failed", "".join(traceback.format_exception(exc)))

