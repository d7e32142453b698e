"""The Ray backend: each run a Ray task that runs its agent (:func:`ray_execute`), retried
when it fails or its node dies, and the driver (:func:`run_ray`) that starts them, prints
their evaluations once each and, on a signal, cancels them so that their agents checkpoint."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

from integrations.study.local import DriverStop, format_eval, run_agent, write_marker
from integrations.study.plan import DONE, ROOT, Run, StudyError
from integrations.study.storage import is_uri, sync_dir, uri_fs, uri_marker_matches


def import_ray() -> Any:
    """The ``ray`` module (``SystemExit`` saying what to install when it is missing)."""
    try:
        import ray
    except ImportError:
        raise SystemExit("--backend ray needs Ray: pip install 'ace-plug[study]' (or pip install 'ray[tune]>=2.40')") from None
    return ray


def _ray_node() -> str:
    """The id of the Ray node this task runs on ("?" outside a Ray worker)."""
    try:
        import ray

        return str(ray.get_runtime_context().get_node_id())
    except Exception:  # noqa: BLE001 - only a label in the driver's line
        return "?"


def ray_execute(run: Run, threads: int, storage: str | None = None, lines: Any = None) -> dict[str, Any]:
    """The body of one Ray task: run the agent (resuming from the run's checkpoint), send its
    evaluations to the driver, write the marker.

    Each evaluation line goes into ``lines`` (a ``ray.util.queue.Queue`` the driver drains
    and prints), or is printed when there is none. Not through the task's stdout: Ray's log
    monitors forward a worker's stdout once per node that tails it, and two nodes on one
    machine share the log folder, so every line reached the driver twice.

    With a URI ``storage``, the run works in a scratch folder of this node: it downloads
    its folder first (a retry on another node resumes from the last uploaded checkpoint),
    uploads it after every new checkpoint and at the end.

    Raises:
        StudyError: the agent exited non-zero (Ray retries the task).
    """
    t0 = time.perf_counter()
    def emit(row: dict[str, float]) -> None:
        if lines is not None:
            lines.put(format_eval(run.name, row))
        else:
            print(format_eval(run.name, row), flush=True)

    if storage is None:
        rc = run_agent(run.command(), run.watch, threads, emit, cwd=ROOT)
        if rc != 0:
            raise StudyError(f"{run.name}: exit {rc} (see {run.watch / 'study_stdout.log'})")
        write_marker(run, time.perf_counter() - t0)
        return {"run": run.rel, "seconds": time.perf_counter() - t0, "node": _ray_node()}
    fs, base = uri_fs(storage)
    remote = f"{base.rstrip('/')}/{run.rel}"
    scratch = Path(tempfile.gettempdir()) / "ace-study" / run.rel
    shutil.rmtree(scratch, ignore_errors=True)
    sync_dir(remote, str(scratch), upload=False, fs=fs)
    local_run = dataclasses.replace(run, out=scratch, argv=with_out(run.argv, scratch))
    stop = threading.Event()

    def uploader() -> None:
        seen = None
        while not stop.wait(5.0):
            ckpt = scratch / "checkpoint.pt"
            mtime = ckpt.stat().st_mtime if ckpt.is_file() else None
            if mtime is not None and mtime != seen:
                seen = mtime
                sync_dir(str(scratch), remote, upload=True, fs=fs)

    thread = threading.Thread(target=uploader, daemon=True)
    thread.start()
    try:
        rc = run_agent(local_run.command(), scratch, threads, emit, cwd=ROOT)
    except BaseException:  # cancelled (the study is stopping): keep the checkpoint the agent just wrote
        stop.set()
        thread.join()
        sync_dir(str(scratch), remote, upload=True, fs=fs)
        raise
    finally:
        stop.set()
        thread.join()
    if rc != 0:
        sync_dir(str(scratch), remote, upload=True, fs=fs)
        raise StudyError(f"{run.name}: exit {rc}")
    seconds = time.perf_counter() - t0
    (scratch / DONE).write_text(json.dumps({"argv": list(run.argv), "seconds": seconds}, indent=2))
    sync_dir(str(scratch), remote, upload=True, fs=fs)
    return {"run": run.rel, "seconds": seconds, "node": _ray_node()}


def with_out(argv: Sequence[str], out: Path) -> tuple[str, ...]:
    """``argv`` with its ``--out`` value replaced by ``out``."""
    argv = list(argv)
    argv[argv.index("--out") + 1] = str(out)
    return tuple(argv)


def init_ray(address: str | None, num_cpus: float | None) -> tuple[Any, bool]:
    """Connect to Ray (joined cluster, or embedded on the local machine); returns the module and
    whether this call started it (and so should shut it down). An already initialised Ray
    (a test fixture, a notebook) is used as it is."""
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    if address and address.startswith("ray://"):  # Ray Client: the cluster's own logging settings
        ray.init(address=address)
    elif address:
        ray.init(address=address, log_to_driver=True)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=True)
    return ray, True


def run_ray(runs: Sequence[Run], *, threads: int = 1, cpus_per_run: float = 1.0, gpus_per_run: float = 0.0,
            max_retries: int = 2, storage: str | None = None, grace_s: float = 60.0) -> list[Run]:
    """Run the unfinished runs as Ray tasks (Ray must be initialised); returns the failed ones.

    A task that fails (agent exit non-zero) or whose worker or node dies is retried up to
    ``max_retries`` times, resuming from the run's checkpoint.

    A SIGTERM / SIGINT / SIGHUP of the driver (main thread) cancels every task
    (``ray.cancel``, not forced: a ``KeyboardInterrupt`` in the task, whose :func:`run_agent`
    then SIGTERMs its agent, which checkpoints at the step it is at); tasks not started yet
    never start. After ``grace_s`` seconds (or at a second signal) the tasks still running are cancelled by force
    (their agents resume from the last periodic checkpoint). Then the driver exits with
    ``128 + signum``, as :func:`run_local` does.
    """
    import ray

    if storage is not None and is_uri(storage):
        todo = [r for r in runs if not uri_marker_matches(storage, r.rel, r.argv)]
    else:
        todo = [r for r in runs if not r.finished()]
    print(f"{len(runs)} runs, {len(runs) - len(todo)} already finished, {len(todo)} to run on Ray "
          f"({cpus_per_run:g} CPU, {gpus_per_run:g} GPU each; cluster: {ray.cluster_resources()})", flush=True)
    task = ray.remote(ray_execute).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=max_retries,
                                           retry_exceptions=True)
    uri = storage if storage is not None and is_uri(storage) else None
    from ray.util.queue import Queue

    lines = Queue(actor_options={"num_cpus": 0})  # the tasks' evaluation lines, printed here once each

    def print_lines() -> None:
        waiting = lines.qsize()
        for line in lines.get_nowait_batch(waiting) if waiting else []:
            print(line, flush=True)

    pending = {task.remote(r, threads, uri, lines): r for r in todo}
    failed: list[Run] = []
    t0 = time.perf_counter()
    done_count = 0
    stopper = DriverStop(grace_s, forward=False)  # records the signals; the tasks are stopped through Ray
    stopper.install()
    force_at: float | None = None
    try:
        while pending:
            if stopper.signum is not None and force_at is None:  # checkpoint, then stop
                print(f"{signal.Signals(stopper.signum).name}: cancelling {len(pending)} Ray tasks (their agents "
                      f"checkpoint and stop; forced after {grace_s:.0f} s)", file=sys.stderr, flush=True)
                for ref in pending:
                    ray.cancel(ref, force=False)
                force_at = time.monotonic() + grace_s
            elif force_at is not None and (time.monotonic() > force_at or stopper.signals > 1) and force_at < math.inf:
                for ref in pending:
                    ray.cancel(ref, force=True)
                force_at = math.inf
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)  # 1 s: a signal is acted on promptly
            print_lines()
            for ref in ready:
                run = pending.pop(ref)
                done_count += 1
                try:
                    info = ray.get(ref)
                    status = f"ok in {info['seconds'] / 60:.1f} min on node {str(info.get('node', '?'))[:12]}"
                except Exception as exc:  # noqa: BLE001 - a failed run is reported, the study goes on
                    if stopper.signum is not None:
                        status = "stopped; resumes from its checkpoint when the study runs again"
                    else:
                        status = (f"FAILED after {max_retries} retries ({type(exc).__name__}: "
                                  f"{str(exc).splitlines()[-1][:300]})")
                    failed.append(run)
                print(f"[{done_count}/{len(todo)}] {run.name}: {status} (study {(time.perf_counter() - t0) / 60:.1f} min)",
                      flush=True)
        print_lines()
    finally:
        stopper.restore()
        ray.kill(cast(Any, lines.actor))
    if uri is not None:
        fs, base = uri_fs(uri)
        for run in runs:  # the logs for the report; the checkpoints stay in the storage
            sync_dir(f"{base.rstrip('/')}/{run.rel}", str(run.out), upload=False, fs=fs,
                     skip=("checkpoint.pt", "tb"))
    stopper.exit()
    return failed
