"""Hyperparameter search on Ray (``--search optuna``): Ray Tune's ``OptunaSearch`` with an
``ASHAScheduler`` on the evaluation return, one search per (env, algo) over ``--space
key=low:high[:log]`` agent settings."""

from __future__ import annotations

import csv
import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from integrations.analysis.logs import env_slug
from integrations.study.local import format_eval, run_agent
from integrations.study.plan import ROOT, Run, StudyError
from integrations.study.ray import with_out


@dataclass(frozen=True)
class Dimension:
    """One searched agent setting: ``key=low:high[:log]``."""

    key: str
    low: float
    high: float
    log: bool
    integer: bool

    def flag(self) -> str:
        """The agent flag of the setting (``eta_max`` -> ``--eta-max``)."""
        return "--" + self.key.replace("_", "-")

    def tune_domain(self) -> Any:
        """The Ray Tune domain the setting is sampled from (integer or float, log or uniform)."""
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
    argv = (*with_out(base.argv, out), *flags)
    run = Run(base.env, base.algo, base.seed, out, argv)

    def report(row: dict[str, float]) -> None:
        print(format_eval(f"{run.name} {trial_id}", row), flush=True)
        tune.report({"return_mean": row["return_mean"], "step": int(row["step"])})

    rc = run_agent(run.command(), out, threads, report, cwd=ROOT)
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
        for result in (grid[i] for i in range(len(grid))):
            metrics = result.metrics or {}
            rows.append({"env": env, "algo": algo, "trial": metrics.get("trial_id", ""),
                         **{d.key: (result.config or {}).get(d.key) for d in dims},
                         "return_mean": metrics.get("return_mean", math.nan), "step": metrics.get("step", 0),
                         "error": "" if result.error is None else type(result.error).__name__})
        best = grid.get_best_result()
        top = best.metrics or {}
        print(f"best for {algo} on {env}: {best.config} -> return {top.get('return_mean', math.nan):.1f} "
              f"at step {top.get('step', 0):,}", flush=True)
    results.mkdir(parents=True, exist_ok=True)
    with open(results / f"{name}_search.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["env"])
        writer.writeheader()
        writer.writerows(rows)
    return rows
