"""Planning a study: its grid (:class:`Study`), the runs it makes (:func:`plan_runs`, seed-major,
population runs packed), their folders and ``study_done.json`` markers, and the agent flags
checked up front (:func:`check_passthrough`). The agents are :mod:`integrations.registry`'s."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from integrations.analysis.logs import env_slug  # one folder naming for runs and their report
from integrations.registry import Agent, algo_table
from integrations.study.spec import EnvSettings

#: The folder that holds ``integrations/`` (a checkout's root, or site-packages).
ROOT = Path(__file__).resolve().parents[2]
#: The study is in a source checkout (the repository's pyproject.toml beside ``integrations/``);
#: False in an installed wheel, where ROOT is site-packages: runs then start in the caller's
#: directory and the default ``--out`` is ``runs/study`` there, never inside site-packages.
CHECKOUT = (ROOT / "pyproject.toml").is_file()
#: A finished run's marker: its argv (a run is skipped when the marker holds the same argv).
DONE = "study_done.json"
#: Flags the study sets for every run itself; passing them through would be ambiguous.
OWNED_FLAGS = ("--env", "--algo", "--seed", "--total-steps", "--eval-every", "--out", "--resume", "--progress",
               "--no-progress", "--no-resume", "--threads", "--population", "--gym-packages")


class StudyError(RuntimeError):
    """A run failed (its process exited non-zero); raised inside Ray tasks so Ray retries."""


def agent_of(algo: str) -> Agent:
    """The agent that trains ``algo`` (``SystemExit`` naming the choices if none does)."""
    try:
        return algo_table()[algo]
    except KeyError:
        raise SystemExit(f"unknown --algos entry {algo!r}; choose from {sorted(algo_table())}") from None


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
    #: packages every run imports before building its environments (the agents' and the
    #: study's ``--gym-packages``): from the study's command line only, never from a spec file.
    gym_packages: list[str] = field(default_factory=list)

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
        """The run as printed: ``<algo> <env> seed <seed>`` (``seeds <a>-<b>`` for a population)."""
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


def plan_runs(study: Study) -> list[Run]:
    """All runs, seed-major so that the algorithms of one (env, seed) run close together in
    time (under parallel jobs they share the machine's load). With ``study.population`` > 1,
    the consecutive seeds of an (env, algo) whose agent supports it are packed into
    population runs of at most that many members (:func:`seed_groups`; the agent says whether
    it can: :meth:`integrations.registry.Agent.supports_population`)."""
    runs = []
    packed = {a for a in study.algos if study.population > 1 and agent_of(a).supports_population()}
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
                packages = ("--gym-packages", *study.gym_packages) if study.gym_packages else ()
                rest = ("--threads", str(study.threads), "--no-progress", *packages, *study.flags_for(env))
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
        if name == "--gym-packages":
            raise SystemExit("--gym-packages among a spec's agent flags: a file never names packages to import; "
                             "pass --gym-packages on the study's command line (it passes them to every run)")
        if name in OWNED_FLAGS:
            raise SystemExit(f"{name} is set by the study itself; use the study's own option")
    from integrations.common.config import build_parser

    for spec in dict.fromkeys(agent_of(a) for a in algos):
        parser = build_parser(spec.config_class())
        parser.prog = f"{spec.module} (checking the study's agent flags)"
        parser.parse_args(list(flags))  # exits with argparse's message on error
