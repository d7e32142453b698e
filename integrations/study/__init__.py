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

The agents come from tables, not from a list kept here: :data:`integrations.registry.AGENTS`
names each agent module, and its ``ALGOS`` (or ``VARIANTS``) table gives the ``--algos`` it
trains. A study spec (``--spec file.toml``, see ``benchmarks/specs/paper_grid.toml``) holds
the grid; command-line options override it.

Usage::

    python -m integrations.study --algos ace sac --envs Hopper-v5 --seeds 0 1 2 \\
        --total-steps 100000 --eval-every 5000 --out runs/study --jobs 2 --hidden 256
    python -m integrations.study --backend ray --address auto --gpus-per-run 0.25 \\
        --spec benchmarks/specs/paper_grid.toml --storage /shared/ace-study --compare ace:sac

Options the study does not know (``--hidden``, ``--batch-size``, ``--preset``, ...) are
passed to every run unchanged, after being checked against the agent of every algorithm
in the study.

One job per module: :mod:`~integrations.study.spec` (the TOML spec),
:mod:`~integrations.study.plan` (the runs of a study), :mod:`~integrations.study.local`
(one agent process, the local driver and its signals), :mod:`~integrations.study.storage`
(``pyarrow.fs`` URIs), :mod:`~integrations.study.ray` (the Ray backend),
:mod:`~integrations.study.search` (the Optuna search) and :mod:`~integrations.study.cli`
(the command line, ``python -m integrations.study``).
"""

from integrations.study.cli import build_study, main, parse_args, write_study_report
from integrations.study.local import NOT_STARTED, DriverStop, EvalTail, execute, format_eval, run_agent, run_local
from integrations.study.plan import (
    DONE,
    OWNED_FLAGS,
    Run,
    Study,
    StudyError,
    agent_of,
    check_passthrough,
    plan_runs,
    seed_groups,
)
from integrations.study.ray import init_ray, run_ray
from integrations.study.search import Dimension, parse_space, run_search
from integrations.study.spec import SPEC_KEYS, EnvSettings, load_spec
from integrations.study.storage import is_uri, sync_dir

__all__ = [
    "Run", "Study", "EnvSettings", "plan_runs", "seed_groups", "agent_of", "check_passthrough", "execute", "run_agent",
    "run_local", "run_ray", "init_ray", "run_search", "parse_space", "Dimension", "load_spec", "SPEC_KEYS", "is_uri",
    "sync_dir", "parse_args", "build_study", "write_study_report", "main", "DONE", "OWNED_FLAGS", "StudyError",
    "DriverStop", "EvalTail", "format_eval", "NOT_STARTED",
]
