"""Studies: algorithms x environments x seeds of any reference agent, on one machine or on Ray.

Every run is one agent process (``python -m integrations.<agent> ...``), so a crash stays in
its run and each run is seeded and single-threaded. Runs live in
``<root>/<env-slug>/<algo>/seed_<seed>/`` (logs, ``eval.csv``, checkpoints, plots). A run
that finished with the same command line is skipped (marker ``study_done.json`` holding
its argv); any other run starts with the agent's ``--resume``, so a study stopped and
started again continues from each run's last checkpoint (``--checkpoint-every`` bounds what
a kill can lose). Runs are ordered seed-major, so the algorithms of one (env, seed) run
close together in time.

Stopping a local study (``kill``, a scheduler's SIGTERM, Ctrl-C, SIGHUP): the driver forwards
SIGTERM to its running agents, which checkpoint at the step they are at and exit; no other
run starts; agents still running after 60 s (or at a second signal) are killed; the driver
exits with ``128 + signum`` (:class:`DriverStop`). On Ray the driver cancels its tasks instead,
and each task SIGTERMs its agent the same way (:func:`run_ray`). A driver killed outright
(SIGKILL) takes its agents with it (``PR_SET_PDEATHSIG``), which then resume from their
periodic checkpoints.

Backends (``--backend``):

* ``local`` (default, nothing to install): ``--jobs`` processes at a time, each with
  ``--threads`` OpenMP/torch threads.
* ``ray`` (``pip install 'ace-plug[study]'``): each run is a Ray task that runs the agent
  process and is retried up to ``--max-retries`` times when it fails or its node dies;
  the retry resumes from the run's own checkpoint. Without ``--address`` Ray starts
  embedded on the local machine (``--num-cpus``); ``--address auto`` or
  ``--address ray://host:10001`` joins a cluster. ``--cpus-per-run`` and
  ``--gpus-per-run`` are the resources of each run (fractions allowed: ``--gpus-per-run
  0.25`` puts four runs on one GPU). ``--storage`` is where runs write: a local path or a
  file system shared by the nodes (default: ``--out``); a URI that ``pyarrow.fs``
  resolves (``s3://``, ``gs://``, ``hdfs://``, ``file://``) makes every run work in a
  scratch folder of its node and copy its folder to the URI after each new checkpoint
  and at the end (a retry elsewhere downloads it first); the driver then copies the logs
  (not the checkpoints) into ``--out`` for the report.
* ``--search optuna`` (Ray only): Ray Tune's ``OptunaSearch`` with an ``ASHAScheduler`` on
  the evaluation return, ``--num-samples`` trials per (env, algo) over ``--space
  key=low:high[:log]`` (any numeric agent setting, e.g. ``causal_temperature=0.3:3:log
  reset_interval=50000:400000 eta_max=0.3:0.9 causal_sample_size=2000:20000
  causal_interval=2000:20000``), seed ``--seeds[0]``.

Every evaluation is printed as it is logged (``[ace Hopper-v5 seed 0] step 10,000:
return 512.3``). The report (``<name>.md``, ``<name>.csv``, plots in ``--results``) is
:func:`integrations.analysis.report.write_report` over the run folders, the same for both
backends (``--ref``, ``--compare``, ``--report-only``).

The agents come from tables, not from a list kept here: :data:`AGENT_SCRIPTS` names each
agent module, and its ``ALGOS`` (or ``VARIANTS``) table gives the ``--algos`` it trains.
A study spec (``--spec file.toml``, see ``benchmarks/specs/paper_grid.toml``) holds the
grid; command-line options override it.

Usage::

    python -m integrations.study --algos ace sac --envs Hopper-v5 --seeds 0 1 2 \\
        --total-steps 100000 --eval-every 5000 --out runs/study --jobs 2 --hidden 256
    python -m integrations.study --backend ray --address auto --gpus-per-run 0.25 \\
        --spec benchmarks/specs/paper_grid.toml --storage /shared/ace-study --compare ace:sac

Options the study does not know (``--hidden``, ``--batch-size``, ``--preset``, ...) are
passed to every run unchanged, after being checked against the agent of every algorithm
in the study.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import importlib
import json
import math
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from integrations.analysis.logs import env_slug  # one folder naming for runs and their report
from integrations.cli import prog

__all__ = [
    "AgentSpec", "AGENT_SCRIPTS", "agent_table", "Run", "Study", "EnvSettings", "env_slug", "plan_runs",
    "check_passthrough", "run_agent", "run_local", "run_ray", "run_search", "parse_space", "load_spec",
    "parse_args", "main", "DONE", "OWNED_FLAGS", "StudyError", "DriverStop", "NOT_STARTED",
]

ROOT = Path(__file__).resolve().parent.parent
#: This file is in a source checkout (the repository's pyproject.toml beside ``integrations/``);
#: False in an installed wheel, where ROOT is site-packages: runs then start in the caller's
#: directory and the default ``--out`` is ``runs/study`` there, never inside site-packages.
CHECKOUT = (ROOT / "pyproject.toml").is_file()
DONE = "study_done.json"
#: Flags the study sets for every run itself; passing them through would be ambiguous.
OWNED_FLAGS = ("--env", "--algo", "--seed", "--total-steps", "--eval-every", "--out", "--resume", "--progress",
               "--no-progress", "--no-resume", "--threads", "--population")
#: How often (seconds) a running run's eval.csv is read for new rows.
POLL_S = 0.5


class StudyError(RuntimeError):
    """A run failed (its process exited non-zero); raised inside Ray tasks so Ray retries."""


# ----------------------------------------------------------------------------- the agents


@dataclass(frozen=True)
class AgentSpec:
    """One agent script: its module (run as ``python -m module``) and its config dataclass.

    The ``--algo`` values it trains are read from the module's ``ALGOS`` table (else the keys
    of ``VARIANTS``, else the ``choices`` of the config's ``algo`` field), so a new variant
    in an agent file needs no change here and a new agent is one entry of
    :data:`AGENT_SCRIPTS`.
    """

    module: str
    config: str

    @property
    def path(self) -> Path:
        """The module's file in this checkout."""
        return ROOT / Path(*self.module.split(".")).with_suffix(".py")

    def config_class(self) -> type:
        """The config dataclass (imports the module)."""
        return getattr(importlib.import_module(self.module), self.config)

    def algos(self) -> tuple[str, ...]:
        """The ``--algo`` values of this agent, from its own tables."""
        mod = importlib.import_module(self.module)
        table = getattr(mod, "ALGOS", None) or tuple(getattr(mod, "VARIANTS", ()) or ())
        if not table:
            fields = {f.name: f for f in dataclasses.fields(self.config_class())}
            table = tuple(fields["algo"].metadata.get("choices", ())) if "algo" in fields else ()
        if not table:
            raise StudyError(f"{self.module} has no ALGOS / VARIANTS table nor choices on its algo flag")
        return tuple(table)


#: Every online reference agent. Agents whose file is not in this checkout are left out.
AGENT_SCRIPTS: tuple[AgentSpec, ...] = (
    AgentSpec("integrations.sac_ace", "SACConfig"),
    AgentSpec("integrations.redq_ace", "REDQConfig"),
    AgentSpec("integrations.bac_ace", "BACConfig"),
    AgentSpec("integrations.drm_ace", "DrMConfig"),
    AgentSpec("integrations.td3_ace", "TD3Config"),
)


@functools.cache
def agent_table() -> dict[str, AgentSpec]:
    """``--algos`` value -> the agent that trains it, built from every agent's own table.

    Raises:
        StudyError: two agents claim the same algorithm name.
    """
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    table: dict[str, AgentSpec] = {}
    for spec in AGENT_SCRIPTS:
        if not spec.path.is_file():
            continue
        for algo in spec.algos():
            if algo in table:
                raise StudyError(f"algorithm {algo!r} is claimed by both {table[algo].module} and {spec.module}")
            table[algo] = spec
    return table


def agent_of(algo: str) -> AgentSpec:
    """The agent that trains ``algo`` (``SystemExit`` naming the choices if none does)."""
    try:
        return agent_table()[algo]
    except KeyError:
        raise SystemExit(f"unknown --algos entry {algo!r}; choose from {sorted(agent_table())}") from None


# ----------------------------------------------------------------------------- planning


@dataclass(frozen=True)
class EnvSettings:
    """Per-environment settings of a study spec: a step budget and extra agent flags."""

    total_steps: int | None = None
    flags: tuple[str, ...] = ()


@dataclass
class Study:
    """What to run: the grid, the budgets and the flags every run gets."""

    algos: list[str]
    envs: list[str]
    seeds: list[int]
    total_steps: int
    eval_every: int
    root: Path
    flags: list[str] = field(default_factory=list)
    env_settings: dict[str, EnvSettings] = field(default_factory=dict)
    #: A command-line ``--total-steps`` wins over the spec's per-env budgets.
    steps_forced: bool = False
    #: torch / OpenMP threads of each run (the agents' ``--threads`` and OMP_NUM_THREADS).
    threads: int = 1
    #: seeds packed per population run (agents with ``--population``); 1: a process per seed.
    population: int = 1

    def steps_for(self, env: str) -> int:
        """The step budget of ``env``."""
        own = self.env_settings.get(env, EnvSettings()).total_steps
        return self.total_steps if self.steps_forced or own is None else own

    def flags_for(self, env: str) -> list[str]:
        """Agent flags of a run on ``env``: the env's own spec flags first, then the
        study-wide ones (the command line's come last there, so they win: argparse keeps
        the last value of a repeated flag)."""
        return [*self.env_settings.get(env, EnvSettings()).flags, *self.flags]


@dataclass(frozen=True)
class Run:
    """One training run of the study."""

    env: str
    algo: str
    seed: int
    out: Path
    argv: tuple[str, ...]
    #: seeds ``seed .. seed + population - 1`` trained together in one process (the agent's
    #: ``--population``): ``out`` is then ``<env-slug>/<algo>``, holding a ``seed_<s>`` per member
    population: int = 1

    @property
    def name(self) -> str:
        if self.population > 1:
            return f"{self.algo} {self.env} seeds {self.seed}-{self.seed + self.population - 1}"
        return f"{self.algo} {self.env} seed {self.seed}"

    @property
    def rel(self) -> str:
        """The run folder relative to the study root (``<env-slug>/<algo>/seed_<seed>``;
        ``<env-slug>/<algo>`` for a population)."""
        if self.population > 1:
            return f"{env_slug(self.env)}/{self.algo}"
        return f"{env_slug(self.env)}/{self.algo}/seed_{self.seed}"

    @property
    def marker(self) -> Path:
        """The ``study_done`` marker of the run (one per population in its folder)."""
        if self.population > 1:
            return self.out / f"study_done_seeds_{self.seed}-{self.seed + self.population - 1}.json"
        return self.out / DONE

    @property
    def watch(self) -> Path:
        """The folder whose ``eval.csv`` is printed as it grows and where the process's
        output goes (a population's first member)."""
        return self.out / f"seed_{self.seed}" if self.population > 1 else self.out

    def command(self, python: str = sys.executable) -> list[str]:
        """The agent process, resuming from the run's checkpoint if there is one."""
        return [python, "-m", agent_of(self.algo).module, *self.argv, "--resume"]

    def finished(self) -> bool:
        """Done before with exactly this command line."""
        return marker_matches(self.marker, self.argv)


def marker_matches(marker: Path, argv: Sequence[str]) -> bool:
    """Whether the ``study_done.json`` at ``marker`` records exactly ``argv``."""
    if not marker.is_file():
        return False
    try:
        return tuple(json.loads(marker.read_text()).get("argv", ())) == tuple(argv)
    except (OSError, json.JSONDecodeError):
        return False


def seed_groups(seeds: Sequence[int], size: int) -> list[tuple[int, int]]:
    """``(first seed, count)`` of runs of consecutive seeds, at most ``size`` each (what one
    population run can train: seeds ``s, s + 1, ...``).

    Example:
        >>> seed_groups([0, 1, 2, 3, 4, 7, 8], 3)
        [(0, 3), (3, 2), (7, 2)]
    """
    groups: list[tuple[int, int]] = []
    for seed in sorted(set(seeds)):
        if groups and groups[-1][0] + groups[-1][1] == seed and groups[-1][1] < size:
            groups[-1] = (groups[-1][0], groups[-1][1] + 1)
        else:
            groups.append((seed, 1))
    return groups


def supports_population(algo: str) -> bool:
    """Whether the agent of ``algo`` trains a ``--population`` (its module says
    ``SUPPORTS_POPULATION = True``)."""
    spec = agent_of(algo)
    return bool(getattr(importlib.import_module(spec.module), "SUPPORTS_POPULATION", False))


def plan_runs(study: Study) -> list[Run]:
    """All runs, seed-major so that the algorithms of one (env, seed) run close together in
    time (under parallel jobs they share the machine's load). With ``study.population`` > 1,
    the consecutive seeds of an (env, algo) whose agent supports it are packed into
    population runs of at most that many members (:func:`seed_groups`)."""
    runs = []
    packed = {a for a in study.algos if study.population > 1 and supports_population(a)}
    groups = seed_groups(study.seeds, study.population) if packed else []
    for seed in study.seeds:
        for env in study.envs:
            for algo in study.algos:
                agent_of(algo)
                group = next((g for g in groups if g[0] == seed), None) if algo in packed else None
                if algo in packed and group is None:  # a later seed of a population started at an earlier one
                    continue
                size = group[1] if group is not None else 1
                out = study.root / env_slug(env) / algo
                if size == 1:
                    out = out / f"seed_{seed}"
                schedule = ("--total-steps", str(study.steps_for(env)), "--eval-every", str(study.eval_every))
                rest = ("--threads", str(study.threads), "--no-progress", *study.flags_for(env))
                if size > 1:
                    argv = ("--env", env, "--algo", algo, "--seed", str(seed), "--population", str(size),
                            "--out", str(out), *schedule, *rest)
                else:  # the order of the argv that finished runs' markers hold
                    argv = ("--env", env, "--algo", algo, "--seed", str(seed), *schedule, "--out", str(out), *rest)
                runs.append(Run(env, algo, seed, out, argv, population=size))
    return runs


def check_passthrough(flags: Sequence[str], algos: Sequence[str]) -> None:
    """Fail fast on a misspelt or study-owned agent option (before hours of runs): the
    options must parse for the agent of every algorithm in the study."""
    for flag_ in flags:
        name = flag_.split("=", 1)[0]
        if name in OWNED_FLAGS:
            raise SystemExit(f"{name} is set by the study itself; use the study's own option")
    from integrations.common.config import build_parser

    for spec in dict.fromkeys(agent_of(a) for a in algos):
        parser = build_parser(spec.config_class())
        parser.prog = f"{spec.module} (checking the study's agent flags)"
        parser.parse_args(list(flags))  # exits with argparse's message on error


# ----------------------------------------------------------------------------- one run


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


def _write_marker(run: Run, seconds: float) -> None:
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
        _write_marker(run, seconds)
    return run, rc, seconds


# ----------------------------------------------------------------------------- local backend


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
    (see :mod:`integrations.common.loop`); no further run starts; after ``grace_s`` seconds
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
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._previous: dict[int, Any] = {}
        self._timer: threading.Timer | None = None

    def add(self, proc: subprocess.Popen) -> None:
        """Track a running agent; one started after the signal is told to stop at once."""
        with self._lock:
            self._procs.add(proc)
            stopping = self.signum is not None
        if stopping:
            _signal_proc(proc, signal.SIGTERM)

    def discard(self, proc: subprocess.Popen) -> None:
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
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()
        if self._timer is not None:
            self._timer.cancel()

    def _handle(self, signum: int, frame: Any) -> None:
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


def _signal_proc(proc: subprocess.Popen, sig: int) -> None:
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


# ----------------------------------------------------------------------------- storage


def is_uri(storage: str | os.PathLike[str] | None) -> bool:
    """Whether ``storage`` names a ``pyarrow.fs`` URI rather than a path."""
    return storage is not None and "://" in str(storage)


def _fs(uri: str) -> tuple[Any, str]:
    import pyarrow.fs

    return pyarrow.fs.FileSystem.from_uri(uri)


def _uri_exists(fs: Any, path: str) -> bool:
    import pyarrow.fs

    return fs.get_file_info(path).type != pyarrow.fs.FileType.NotFound


def sync_dir(src: str, dst: str, *, upload: bool, fs: Any, skip: Sequence[str] = ()) -> None:
    """Copy the folder ``src`` to ``dst`` (one side local, the other on ``fs``), file by file;
    names in ``skip`` are left out."""
    import pyarrow.fs

    local = pyarrow.fs.LocalFileSystem()
    src_fs, dst_fs = (local, fs) if upload else (fs, local)
    selector = pyarrow.fs.FileSelector(src, recursive=True, allow_not_found=True)
    for info in src_fs.get_file_info(selector):
        if info.type != pyarrow.fs.FileType.File:
            continue
        rel = info.path[len(src.rstrip("/")) + 1:]
        if any(part in skip for part in rel.split("/")):
            continue
        target = f"{dst.rstrip('/')}/{rel}"
        dst_fs.create_dir(target.rsplit("/", 1)[0], recursive=True)
        pyarrow.fs.copy_files(info.path, target, source_filesystem=src_fs, destination_filesystem=dst_fs)


def _uri_marker_matches(uri: str, rel: str, argv: Sequence[str]) -> bool:
    fs, base = _fs(uri)
    path = f"{base.rstrip('/')}/{rel}/{DONE}"
    if not _uri_exists(fs, path):
        return False
    with fs.open_input_stream(path) as fh:
        try:
            return tuple(json.loads(fh.read().decode()).get("argv", ())) == tuple(argv)
        except json.JSONDecodeError:
            return False


# ----------------------------------------------------------------------------- Ray backend


def _import_ray() -> Any:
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
    here = Path(importlib.import_module("integrations").__file__).resolve().parent.parent

    def emit(row: dict[str, float]) -> None:
        if lines is not None:
            lines.put(format_eval(run.name, row))
        else:
            print(format_eval(run.name, row), flush=True)

    if storage is None:
        rc = run_agent(run.command(), run.watch, threads, emit, cwd=here)
        if rc != 0:
            raise StudyError(f"{run.name}: exit {rc} (see {run.watch / 'study_stdout.log'})")
        _write_marker(run, time.perf_counter() - t0)
        return {"run": run.rel, "seconds": time.perf_counter() - t0, "node": _ray_node()}
    fs, base = _fs(storage)
    remote = f"{base.rstrip('/')}/{run.rel}"
    scratch = Path(tempfile.gettempdir()) / "ace-study" / run.rel
    shutil.rmtree(scratch, ignore_errors=True)
    sync_dir(remote, str(scratch), upload=False, fs=fs)
    local_run = dataclasses.replace(run, out=scratch, argv=_with_out(run.argv, scratch))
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
        rc = run_agent(local_run.command(), scratch, threads, emit, cwd=here)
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


def _with_out(argv: Sequence[str], out: Path) -> tuple[str, ...]:
    argv = list(argv)
    argv[argv.index("--out") + 1] = str(out)
    return tuple(argv)


def init_ray(address: str | None, num_cpus: float | None) -> tuple[Any, bool]:
    """Connect to Ray (joined cluster, or embedded on the local machine); returns the module and
    whether this call started it (and so should shut it down). An already initialised Ray
    (a test fixture, a notebook) is used as it is."""
    ray = _import_ray()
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
        todo = [r for r in runs if not _uri_marker_matches(storage, r.rel, r.argv)]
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
        ray.kill(lines.actor)
    if uri is not None:
        fs, base = _fs(uri)
        for run in runs:  # the logs for the report; the checkpoints stay in the storage
            sync_dir(f"{base.rstrip('/')}/{run.rel}", str(run.out), upload=False, fs=fs,
                     skip=("checkpoint.pt", "tb"))
    stopper.exit()
    return failed


# ----------------------------------------------------------------------------- search


@dataclass(frozen=True)
class Dimension:
    """One searched agent setting: ``key=low:high[:log]``."""

    key: str
    low: float
    high: float
    log: bool
    integer: bool

    def flag(self) -> str:
        return "--" + self.key.replace("_", "-")

    def tune_domain(self) -> Any:
        from ray import tune

        if self.integer:
            return (tune.lograndint if self.log else tune.randint)(int(self.low), int(self.high) + 1)
        return (tune.loguniform if self.log else tune.uniform)(self.low, self.high)


def parse_space(items: Sequence[str], config_classes: Sequence[type]) -> list[Dimension]:
    """``key=low:high[:log]`` items -> dimensions; the key must be a numeric field of every
    agent config in the study (dashes or underscores).

    >>> from integrations.sac_ace import SACConfig
    >>> parse_space(["causal-temperature=0.3:3:log", "reset_interval=1000:5000"], [SACConfig])
    [Dimension(key='causal_temperature', low=0.3, high=3.0, log=True, integer=False), \
Dimension(key='reset_interval', low=1000.0, high=5000.0, log=False, integer=True)]
    """
    dims = []
    for item in items:
        key, sep, rng = item.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")
        parts = rng.split(":")
        if not sep or len(parts) not in (2, 3) or (len(parts) == 3 and parts[2] != "log"):
            raise SystemExit(f"--space {item!r}: expected key=low:high or key=low:high:log")
        try:
            low, high = float(parts[0]), float(parts[1])
        except ValueError:
            raise SystemExit(f"--space {item!r}: low and high must be numbers") from None
        log = len(parts) == 3
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise SystemExit(f"--space {item!r}: need finite low < high, got {low:g} and {high:g}")
        if log and low <= 0:
            raise SystemExit(f"--space {item!r}: a log range needs low > 0, got {low:g}")
        integer = None
        for cls in config_classes:
            types = {f.name: f.type for f in dataclasses.fields(cls)}
            if key not in types:
                raise SystemExit(f"--space {item!r}: {cls.__name__} has no setting {key!r}")
            kind = str(types[key])
            if kind not in ("int", "float", "<class 'int'>", "<class 'float'>"):
                raise SystemExit(f"--space {item!r}: {cls.__name__}.{key} is {kind}, not a number")
            integer = "int" in kind if integer is None else integer
        if integer and not (low.is_integer() and high.is_integer()):
            raise SystemExit(f"--space {item!r}: {key} is an integer setting, got {low:g}:{high:g}")
        dims.append(Dimension(key, low, high, log, bool(integer)))
    return dims


def _trial(config: dict[str, Any], *, base: Run, root: str, threads: int, dims: list[Dimension]) -> None:
    """One Tune trial: the agent with the sampled settings, each evaluation reported to Tune
    (ASHA stops the trial early on ``return_mean``; the agent is then terminated)."""
    from ray import tune

    trial_id = tune.get_context().get_trial_id()
    out = Path(root) / "search" / env_slug(base.env) / base.algo / trial_id
    flags: list[str] = []
    for d in dims:
        value = config[d.key]
        flags += [d.flag(), str(int(value) if d.integer else float(value))]
    argv = (*_with_out(base.argv, out), *flags)
    run = Run(base.env, base.algo, base.seed, out, argv)
    here = Path(importlib.import_module("integrations").__file__).resolve().parent.parent

    def report(row: dict[str, float]) -> None:
        print(format_eval(f"{run.name} {trial_id}", row), flush=True)
        tune.report({"return_mean": row["return_mean"], "step": int(row["step"])})

    rc = run_agent(run.command(), out, threads, report, cwd=here)
    if rc != 0:
        raise StudyError(f"trial {trial_id}: exit {rc} (see {out / 'study_stdout.log'})")


def run_search(runs: Sequence[Run], *, dims: list[Dimension], num_samples: int, threads: int, cpus_per_run: float,
               gpus_per_run: float, max_retries: int, eval_every: int, root: Path, results: Path,
               name: str) -> list[dict[str, Any]]:
    """Ray Tune's Optuna search with ASHA, one search per (env, algo) of ``runs`` (the first
    seed's run is the template); writes ``<results>/<name>_search.csv`` and returns its rows
    (one per trial: env, algo, trial, the sampled settings, the last return and its step)."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    templates: dict[tuple[str, str], Run] = {}
    for run in runs:
        templates.setdefault((run.env, run.algo), run)
    rows: list[dict[str, Any]] = []
    for (env, algo), base in templates.items():
        total = int(base.argv[base.argv.index("--total-steps") + 1])
        trainable = tune.with_resources(
            functools.partial(_trial, base=base, root=str(root.resolve()), threads=threads, dims=dims),
            {"cpu": cpus_per_run, "gpu": gpus_per_run})
        scheduler = ASHAScheduler(time_attr="step", max_t=total, grace_period=min(eval_every, total),
                                  reduction_factor=2)
        tuner = tune.Tuner(
            trainable,
            param_space={d.key: d.tune_domain() for d in dims},
            tune_config=tune.TuneConfig(search_alg=OptunaSearch(seed=base.seed), scheduler=scheduler,
                                        num_samples=num_samples, metric="return_mean", mode="max"),
            run_config=tune.RunConfig(name=f"search-{env_slug(env)}-{algo}",
                                      storage_path=str((root / "search" / "_tune").resolve()),
                                      failure_config=tune.FailureConfig(max_failures=max_retries), verbose=0),
        )
        grid = tuner.fit()
        for result in grid:
            metrics = result.metrics or {}
            rows.append({"env": env, "algo": algo, "trial": metrics.get("trial_id", ""),
                         **{d.key: (result.config or {}).get(d.key) for d in dims},
                         "return_mean": metrics.get("return_mean", math.nan), "step": metrics.get("step", 0),
                         "error": "" if result.error is None else type(result.error).__name__})
        best = grid.get_best_result()
        print(f"best for {algo} on {env}: {best.config} -> return {best.metrics.get('return_mean', math.nan):.1f} "
              f"at step {best.metrics.get('step', 0):,}", flush=True)
    results.mkdir(parents=True, exist_ok=True)
    with open(results / f"{name}_search.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["env"])
        writer.writeheader()
        writer.writerows(rows)
    return rows


# ----------------------------------------------------------------------------- spec file


#: Study options a spec file may set (its top-level keys), with their command-line defaults.
SPEC_KEYS: dict[str, Any] = {"algos": ["ace", "sac"], "envs": ["HalfCheetah-v5"], "seeds": [0, 1, 2],
                             "total_steps": 20_000, "eval_every": 2_000, "flags": []}


def load_spec(path: Path) -> tuple[dict[str, Any], dict[str, EnvSettings]]:
    """Read a study spec (TOML): top-level ``algos``, ``envs``, ``seeds``, ``total_steps``,
    ``eval_every``, ``flags`` (agent flags for every run), and per-env tables
    ``[env."<name>"]`` with ``total_steps`` and ``flags``.

    Raises:
        SystemExit: the file is missing, not TOML, or has an unknown key or a wrong type.
    """
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemExit(f"--spec {path}: {exc}") from None
    env_tables = data.pop("env", {})
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise SystemExit(f"--spec {path}: unknown keys {unknown}; known: {sorted(SPEC_KEYS)} and [env.\"<name>\"]")
    for key, value in data.items():
        expected = type(SPEC_KEYS[key])
        if not isinstance(value, expected) or (expected is list and key == "seeds" and
                                               not all(isinstance(s, int) for s in value)):
            raise SystemExit(f"--spec {path}: {key} must be a {expected.__name__}, got {value!r}")
    envs: dict[str, EnvSettings] = {}
    for name, table in env_tables.items():
        bad = sorted(set(table) - {"total_steps", "flags"})
        if bad:
            raise SystemExit(f"--spec {path}: [env.{name!r}] has unknown keys {bad}; known: total_steps, flags")
        envs[name] = EnvSettings(table.get("total_steps"), tuple(str(f) for f in table.get("flags", ())))
    data["flags"] = [str(f) for f in data.get("flags", [])]
    return data, envs


# ----------------------------------------------------------------------------- command line


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[str]]:
    """The study's options and the agent flags it passes through."""
    p = argparse.ArgumentParser(prog=prog("python -m integrations.study"), description=__doc__.split("\n\n")[0],
                                epilog="Unknown options are passed to every run (see the agents' --help).")
    p.add_argument("--spec", type=Path, default=None, help="study spec (TOML); command-line options override it")
    p.add_argument("--algos", nargs="+", default=None, help=f"--algo values of the agents (default {SPEC_KEYS['algos']})")
    p.add_argument("--envs", nargs="+", default=None,
                   help="environments, as integrations.common.make_env names: a gymnasium id (HalfCheetah-v5), "
                        "metaworld/<task>, dmc/<domain>-<task>, panda/<id>, ... (default: the spec's, "
                        f"else {' '.join(SPEC_KEYS['envs'])})")
    p.add_argument("--seeds", nargs="+", type=int, default=None,
                   help="seeds of every (env, algo), one run each, e.g. --seeds 0 1 2 (default: the spec's, "
                        f"else {' '.join(map(str, SPEC_KEYS['seeds']))})")
    p.add_argument("--total-steps", type=int, default=None, help="steps per run (overrides the spec's per-env budgets)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="evaluate every this many environment steps (the agents' --eval-every; the report "
                        "compares runs at their common evaluation steps; default: the spec's, "
                        f"else {SPEC_KEYS['eval_every']})")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "_runs" / "study" if CHECKOUT else Path("runs", "study"),
                   help="root of the run folders (installed: runs/study in the current directory)")
    p.add_argument("--results", type=Path, default=None, help="folder of the report (default: --out)")
    p.add_argument("--name", default="study", help="stem of the report files (<name>.md/.csv, plots)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--jobs", type=int, default=1, help="local: runs in parallel (processes)")
    p.add_argument("--threads", type=int, default=1, help="torch / OpenMP threads per run (the agents' --threads)")
    p.add_argument("--population", type=int, default=1,
                   help="train up to this many consecutive seeds of an (env, algo) in one process with batched "
                        "networks (the agents' --population; SAC variants and BAC); 1: one process per seed")
    p.add_argument("--address", default=None, help="ray: cluster to join ('auto', 'ray://host:10001'); none: embedded")
    p.add_argument("--num-cpus", type=float, default=None, help="ray, embedded: CPUs Ray may use (default: all)")
    p.add_argument("--cpus-per-run", type=float, default=1.0, help="ray: CPUs of each run (fractions allowed)")
    p.add_argument("--gpus-per-run", type=float, default=0.0, help="ray: GPUs of each run (0.25: four runs per GPU)")
    p.add_argument("--max-retries", type=int, default=2, help="ray: retries of a failed run (each resumes)")
    p.add_argument("--storage", default=None,
                   help="ray: where runs write: a path shared by the nodes, or a pyarrow.fs URI (default: --out)")
    p.add_argument("--search", choices=("optuna",), default=None, help="ray: hyperparameter search instead of a grid")
    p.add_argument("--num-samples", type=int, default=8, help="search: trials per (env, algo)")
    p.add_argument("--space", nargs="+", default=[], help="search: key=low:high[:log] agent settings")
    p.add_argument("--ref", nargs="+", default=[], help="report: reference returns (see integrations.analysis.report)")
    p.add_argument("--compare", nargs="+", default=[], help="report: pairs X:Y for P(X > Y), e.g. ace:sac")
    p.add_argument("--report-only", action="store_true", help="only report the runs already in --out")
    p.add_argument("--dry-run", action="store_true", help="print the runs' commands and exit")
    args, passthrough = p.parse_known_args(argv)
    for name in ("jobs", "threads", "max_retries", "num_samples", "total_steps", "eval_every", "population"):
        value = getattr(args, name)
        if value is not None and value < (0 if name == "max_retries" else 1):
            p.error(f"--{name.replace('_', '-')} must be >= {0 if name == 'max_retries' else 1}, got {value}")
    for name in ("cpus_per_run", "gpus_per_run"):
        if getattr(args, name) < 0:
            p.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.backend == "local":
        for name in ("address", "storage", "search"):
            if getattr(args, name) is not None:
                p.error(f"--{name} needs --backend ray")
    if args.population > 1 and (args.search or is_uri(args.storage)):
        p.error("--population packs grid runs on a local or shared path: not with --search or a URI --storage")
    if args.search and not args.space:
        p.error("--search needs --space key=low:high[:log] ...")
    return args, passthrough


def build_study(args: argparse.Namespace, passthrough: Sequence[str]) -> Study:
    """The study of the command line over the spec file (if any) over the defaults."""
    spec: dict[str, Any] = {}
    env_settings: dict[str, EnvSettings] = {}
    if args.spec is not None:
        spec, env_settings = load_spec(args.spec)
    merged = {k: spec.get(k, default) for k, default in SPEC_KEYS.items()}
    for key in ("algos", "envs", "seeds", "total_steps", "eval_every"):
        if getattr(args, key) is not None:
            merged[key] = getattr(args, key)
    # absolute: Ray workers and the agents start in the package's folder, not the caller's
    root = (Path(args.storage) if args.storage and not is_uri(args.storage) else args.out).absolute()
    return Study(algos=list(merged["algos"]), envs=list(merged["envs"]), seeds=[int(s) for s in merged["seeds"]],
                 total_steps=int(merged["total_steps"]), eval_every=int(merged["eval_every"]), root=root,
                 flags=[*merged["flags"], *passthrough], env_settings=env_settings,
                 steps_forced=args.total_steps is not None, threads=args.threads, population=args.population)


def write_study_report(study: Study, args: argparse.Namespace, header: str) -> Path | None:
    """The report over the run folders (:func:`integrations.analysis.report.write_report`)."""
    results = args.results or study.root
    results.mkdir(parents=True, exist_ok=True)
    try:
        from integrations.analysis.report import parse_compare, write_report
        from integrations.analysis.scores import parse_refs
    except ImportError as exc:
        print(f"no report: integrations.analysis.report is not available ({exc})", file=sys.stderr)
        return None
    try:
        write_report(study.root, results, name=args.name, refs=parse_refs(args.ref) if args.ref else None,
                     compare=parse_compare(args.compare) if args.compare else (), header=header)
    except FileNotFoundError as exc:  # no run has logged an evaluation yet
        print(f"no report: {exc}", file=sys.stderr)
        return None
    path = results / f"{args.name}.md"
    if path.is_file():
        print("\n" + path.read_text())
    print(f"report: {path}, {results / (args.name + '.csv')}")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """The study command; returns the exit status (1 if a run failed)."""
    args, passthrough = parse_args(argv)
    study = build_study(args, passthrough)
    for flags in dict.fromkeys(tuple(study.flags_for(env)) for env in study.envs):
        check_passthrough(flags, study.algos)
    runs = plan_runs(study)
    if args.dry_run:
        for run in runs:
            print(shlex.join(run.command()))
        return 0
    failed: list[Run] = []
    t0 = time.perf_counter()
    if args.search:
        if args.backend != "ray":
            raise SystemExit("--search needs --backend ray")
        dims = parse_space(args.space, [agent_of(a).config_class() for a in study.algos])
        _, started = init_ray(args.address, args.num_cpus)
        try:
            rows = run_search(runs, dims=dims, num_samples=args.num_samples, threads=args.threads,
                       cpus_per_run=args.cpus_per_run, gpus_per_run=args.gpus_per_run, max_retries=args.max_retries,
                       eval_every=study.eval_every, root=study.root, results=args.results or study.root, name=args.name)
        finally:
            if started:
                _import_ray().shutdown()
        errors = [r for r in rows if r["error"]]
        if errors:
            print(f"{len(errors)} of {len(rows)} trials failed: " + ", ".join(str(r["trial"]) for r in errors),
                  file=sys.stderr)
        return 1 if errors else 0
    if not args.report_only:
        if args.backend == "ray":
            ray, started = init_ray(args.address, args.num_cpus)
            try:
                failed = run_ray(runs, threads=args.threads, cpus_per_run=args.cpus_per_run,
                                 gpus_per_run=args.gpus_per_run, max_retries=args.max_retries,
                                 storage=args.storage if is_uri(args.storage) else None)
            finally:
                if started:
                    ray.shutdown()
        else:
            failed = run_local(runs, args.jobs, args.threads)
    command = "python -m integrations.study " + shlex.join(argv if argv is not None else sys.argv[1:])
    header = (f"# Study: {', '.join(study.algos)} on {', '.join(study.envs)}, seeds "
              f"{' '.join(map(str, study.seeds))}\n\nCommand: `{command}`")
    if not args.report_only:
        where = f"{args.jobs} parallel jobs" if args.backend == "local" else "Ray"
        header += f"\n\nWall time of the runs: {(time.perf_counter() - t0) / 60:.1f} min with {where}."
    write_study_report(study, args, header)
    if failed:
        print(f"{len(failed)} runs failed: " + ", ".join(r.name for r in failed), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    # Run the importable module's main, not this __main__ copy: Ray pickles functions by
    # their module, and its workers import integrations.study, never this script.
    from integrations.study import main as _main

    sys.exit(_main())
