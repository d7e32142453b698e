"""Runs as local processes: one agent process with its evaluations printed as they are logged
(:func:`run_agent`), the local driver (:func:`run_local`, ``--jobs`` at a time) and its
signal handling (:class:`DriverStop`: a SIGTERM makes the agents checkpoint before the
driver exits). The Ray backend runs each task's agent through :func:`run_agent` too."""

from __future__ import annotations

import csv
import json
import math
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from integrations.study.plan import CHECKOUT, ROOT, Run

#: How often (seconds) a running run's eval.csv is read for new rows.
POLL_S = 0.5


def _die_with_parent() -> None:
    """In the child, before exec: get SIGKILL when the process that started it dies (Linux),
    so a Ray worker that is killed takes its agent process with it and a retry never runs
    beside an orphan writing the same folder."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1


class EvalTail:
    """New complete rows of a run's ``eval.csv`` since the last call.

    A resumed run rewrites the file without the rows after its checkpoint; rows are only
    reported once each, by step, so a resume never prints an evaluation twice.
    """

    def __init__(self, path: Path) -> None:
        self.path, self.last_step = path, -math.inf

    def new_rows(self) -> list[dict[str, float]]:
        """The complete rows with a step past the last reported one, as numbers (nan for empty cells)."""
        if not self.path.is_file():
            return []
        try:
            with open(self.path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if None not in r.values() and r.get("step")]
        except OSError:
            return []
        out = []
        for row in rows:
            try:
                values = {k: float(v) if v != "" else math.nan for k, v in row.items()}
            except ValueError:  # a torn last line
                continue
            if values["step"] > self.last_step:
                self.last_step = values["step"]
                out.append(values)
        return out


def format_eval(name: str, row: Mapping[str, float]) -> str:
    """One printed evaluation line."""
    text = f"[{name}] step {int(row['step']):,}: return {row.get('return_mean', math.nan):.1f}"
    success = row.get("success_rate", math.nan)
    return text + (f", success {success:.2f}" if math.isfinite(success) else "")


def run_agent(cmd: Sequence[str], out: Path, threads: int = 1, on_eval: Callable[[dict[str, float]], None] | None = None,
              cwd: Path | None = None, pid_file: bool = True) -> int:
    """Run one agent process writing ``out``; call ``on_eval`` with each new evaluation row.

    The process has ``threads`` OpenMP/MKL threads, its output appended to
    ``out/study_stdout.log``, and is killed when the caller's process dies
    (:func:`_die_with_parent`); its pid is written to ``out/study_agent.pid`` while it runs.
    Returns its exit status (negative: killed by that signal).
    """
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads), PYTHONUNBUFFERED="1")
    tail = EvalTail(out / "eval.csv")
    tail.new_rows()  # rows of an earlier attempt were reported then
    with open(out / "study_stdout.log", "a") as log:
        log.write(f"\n$ {shlex.join(cmd)}\n")
        log.flush()
        proc = subprocess.Popen(list(cmd), cwd=cwd or (ROOT if CHECKOUT else None), env=env, stdout=log, stderr=subprocess.STDOUT,
                                preexec_fn=_die_with_parent)
        if pid_file:
            (out / "study_agent.pid").write_text(f"{proc.pid}\n")
        stopper = _driver_stop  # the local driver's, to forward a SIGTERM to this agent
        if stopper is not None:
            stopper.add(proc)
        try:
            while True:
                try:
                    rc = proc.wait(timeout=POLL_S)
                    break
                except subprocess.TimeoutExpired:
                    pass
                finally:
                    if on_eval is not None:
                        for row in tail.new_rows():
                            on_eval(row)
        finally:
            if proc.poll() is None:  # the caller was interrupted (or Tune stopped the trial)
                proc.terminate()  # the agent checkpoints and stops on SIGTERM
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
            if stopper is not None:
                stopper.discard(proc)
            if pid_file:
                (out / "study_agent.pid").unlink(missing_ok=True)
    return rc


def write_marker(run: Run, seconds: float) -> None:
    """Write ``run``'s ``study_done`` marker: it finished with its argv in ``seconds``."""
    run.marker.write_text(json.dumps({"argv": list(run.argv), "seconds": seconds}, indent=2))


def execute(run: Run, threads: int, verbose: bool = True) -> tuple[Run, int, float]:
    """Run one training process (resuming from its checkpoint if any); returns its exit code
    (:data:`NOT_STARTED` when the study is stopping, see :class:`DriverStop`)."""
    if _driver_stop is not None and _driver_stop.signum is not None:
        return run, NOT_STARTED, 0.0
    t0 = time.perf_counter()
    rc = run_agent(run.command(), run.watch, threads, (lambda row: print(format_eval(run.name, row), flush=True))
                   if verbose else None)
    seconds = time.perf_counter() - t0
    if rc == 0:
        write_marker(run, seconds)
    return run, rc, seconds


#: :func:`execute`'s exit code for a run it did not start because the study is stopping.
NOT_STARTED = -1000

#: The local driver's :class:`DriverStop` while :func:`run_local` runs (None otherwise):
#: :func:`run_agent` registers its agent process with it.
_driver_stop: DriverStop | None = None


class DriverStop:
    """The local study driver's SIGTERM / SIGINT / SIGHUP: its agents checkpoint before it exits.

    Without it a signal ends the driver at once and ``PR_SET_PDEATHSIG`` (:func:`_die_with_parent`)
    SIGKILLs its agents, which lose the steps since their last periodic checkpoint. With it
    (installed by :func:`run_local` in the main thread), the first signal forwards SIGTERM to
    every running agent, which finishes its step, writes a checkpoint at that step and exits
    (see :mod:`integrations.common.runtime.signals`); no further run starts; after ``grace_s`` seconds
    (or at a second signal) agents still running are SIGKILLed. :func:`run_local` then exits
    with ``128 + signum`` (143 for SIGTERM, 130 for SIGINT). PDEATHSIG stays the fallback for a
    driver killed outright (SIGKILL). Rerunning the same command resumes every run.
    ``forward=False`` (:func:`run_ray`) only records the signals: Ray stops the tasks.
    """

    def __init__(self, grace_s: float = 60.0, *, forward: bool = True) -> None:
        if not grace_s > 0:
            raise ValueError(f"grace_s must be > 0 seconds, got {grace_s}")
        self.grace_s = grace_s
        self.forward = forward  # False: only record the signals (run_ray stops its tasks itself)
        self.signum: int | None = None
        self.signals = 0
        self._procs: set[subprocess.Popen[bytes]] = set()
        self._lock = threading.Lock()
        self._previous: dict[int, Any] = {}
        self._timer: threading.Timer | None = None

    def add(self, proc: subprocess.Popen[bytes]) -> None:
        """Track a running agent; one started after the signal is told to stop at once."""
        with self._lock:
            self._procs.add(proc)
            stopping = self.signum is not None
        if stopping:
            _signal_proc(proc, signal.SIGTERM)

    def discard(self, proc: subprocess.Popen[bytes]) -> None:
        """Stop tracking an agent (it exited)."""
        with self._lock:
            self._procs.discard(proc)

    def install(self) -> None:
        """Handle SIGTERM, SIGINT and SIGHUP (main thread only; ignored signals stay ignored)."""
        if threading.current_thread() is not threading.main_thread():
            return
        for name in ("SIGTERM", "SIGINT", "SIGHUP"):
            sig = getattr(signal, name, None)
            if sig is None or signal.getsignal(sig) == signal.SIG_IGN:
                continue
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        """Put back the signal handlers :meth:`install` replaced; cancel the grace timer."""
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._timer is not None:
            self._timer.cancel()

    def _handle(self, signum: int, frame: Any) -> None:
        """The signal handler: record it; forward SIGTERM to the agents (first signal) or kill them (second)."""
        self.signals += 1
        if not self.forward:
            self.signum = signum if self.signum is None else self.signum
            return
        if self.signum is not None:  # a second signal: stop now
            self.kill_all()
            return
        self.signum = signum
        with self._lock:
            procs = list(self._procs)
        os.write(2, (f"\n{signal.Signals(signum).name}: asking {len(procs)} running agents to checkpoint and stop "
                     f"(SIGKILL after {self.grace_s:.0f} s or at a second signal); no new run starts\n").encode())
        for proc in procs:
            _signal_proc(proc, signal.SIGTERM)
        self._timer = threading.Timer(self.grace_s, self.kill_all)
        self._timer.daemon = True
        self._timer.start()

    def kill_all(self) -> None:
        """SIGKILL the agents still running (they resume from their last checkpoint)."""
        with self._lock:
            procs = list(self._procs)
        for proc in procs:
            _signal_proc(proc, signal.SIGKILL)

    def exit(self) -> None:
        """After the runs ended: leave as the signal says (nothing when none came)."""
        if self.signum is None:
            return
        name = signal.Signals(self.signum).name
        print(f"{name}: study stopped; the runs that were running checkpointed (see their study_stdout.log); "
              "run the same command again to resume", file=sys.stderr, flush=True)
        raise SystemExit(128 + self.signum)


def _signal_proc(proc: subprocess.Popen[bytes], sig: int) -> None:
    """Send ``sig`` to ``proc`` if it still runs."""
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except (ProcessLookupError, OSError):  # it exited meanwhile
            pass


def run_local(runs: Sequence[Run], jobs: int, threads: int, verbose: bool = True, grace_s: float = 60.0) -> list[Run]:
    """Run the unfinished runs as local processes, ``jobs`` at a time; returns the failed ones.

    A SIGTERM / SIGINT / SIGHUP of the driver makes the running agents checkpoint first
    (:class:`DriverStop`, waiting at most ``grace_s`` seconds), then ends the driver with
    ``128 + signum``.
    """
    global _driver_stop
    todo = [r for r in runs if not r.finished()]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run, {jobs} at a time", flush=True)
    failed: list[Run] = []
    t0 = time.perf_counter()
    stopper = DriverStop(grace_s)
    _driver_stop = stopper
    stopper.install()
    try:
        with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
            futures = [pool.submit(execute, r, threads, verbose) for r in todo]
            for done, fut in enumerate(as_completed(futures), 1):
                run, rc, seconds = fut.result()
                if rc == NOT_STARTED:
                    continue
                if stopper.signum is not None and rc != 0:
                    status = f"stopped (exit {rc}); resumes from its checkpoint when the study runs again"
                else:
                    status = "ok" if rc == 0 else f"FAILED (exit {rc}, see {run.watch / 'study_stdout.log'})"
                print(f"[{done}/{len(todo)}] {run.name}: {status} in {seconds / 60:.1f} min "
                      f"(study {(time.perf_counter() - t0) / 60:.1f} min)", flush=True)
                if rc != 0:
                    failed.append(run)
    finally:
        stopper.restore()
        _driver_stop = None
    stopper.exit()
    return failed
