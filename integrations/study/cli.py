"""The study's command line (``python -m integrations.study``, ``ace-study``): options over the
spec over the defaults, then a dry run, a search, or the runs on the local or Ray backend,
and the report over the run folders (:func:`integrations.analysis.report.write_report`).

Environments of one's own: ``--gym-packages mypkg --envs MyEnv-v0`` imports ``mypkg`` (which
registers ``MyEnv-v0`` with ``gymnasium.register``) in the driver, to fail fast, and passes
``--gym-packages mypkg`` to every run, so each run and each ``--resume`` of it imports it too.
Only the command line names packages: a spec whose ``flags`` hold ``--gym-packages`` is
refused (:func:`~integrations.study.plan.check_passthrough`): a file never decides what code
is imported."""

from __future__ import annotations

import argparse
import importlib
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from integrations.cli import prog
from integrations.study.local import run_local
from integrations.study.plan import CHECKOUT, ROOT, Run, Study, agent_of, check_passthrough, plan_runs
from integrations.study.ray import import_ray, init_ray, run_ray
from integrations.study.search import parse_space, run_search
from integrations.study.spec import SPEC_KEYS, EnvSettings, load_spec
from integrations.study.storage import is_uri


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[str]]:
    """The study's options and the agent flags it passes through."""
    p = argparse.ArgumentParser(prog=prog("python -m integrations.study"), description=str(importlib.import_module("integrations.study").__doc__).split("\n\n")[0],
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
    p.add_argument("--gym-packages", nargs="+", default=[], metavar="PACKAGE",
                   help="import these packages (which register gymnasium ids of your own, --envs MyEnv-v0) here "
                        "and in every run (the agents' --gym-packages); only from this command line: a spec "
                        "file cannot name packages to import")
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
                 steps_forced=args.total_steps is not None, threads=args.threads, population=args.population,
                 gym_packages=list(args.gym_packages))


def check_gym_packages(study: Study) -> None:
    """Fail fast, before any run starts: the study's ``--gym-packages`` are imported here (a
    misspelt or missing one is named now, not in every run's log); ``SystemExit`` if one
    cannot be."""
    if not study.gym_packages:
        return
    from integrations.common.envs import GymPackageError, import_gym_packages

    try:
        for package, ids in import_gym_packages(study.gym_packages).items():
            print(f"gym packages: {package} registers {', '.join(ids) or 'no new gymnasium id'}", file=sys.stderr)
    except (GymPackageError, TypeError, ValueError) as err:
        raise SystemExit(str(err)) from None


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
    check_gym_packages(study)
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
                import_ray().shutdown()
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
