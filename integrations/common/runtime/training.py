"""The off-policy training loop every online reference agent shares: :func:`run_off_policy`
(one run) and :func:`train_runs` (one run, or the members of a population in lockstep), each
run's side of it a :class:`~integrations.common.runtime.run.TrainingRun`.

Random actions for the first ``learning_starts`` steps, then the agent's policy; one or
more updates per environment step once ``update_after`` steps are stored (by default when
the random steps end; the authors' code updates during them); evaluation every
``eval_every`` steps (mean return and success rate); a live tqdm bar (steps, steps/s, last
return, success, causal weights); CSV + TensorBoard logs; atomic checkpoints every
``checkpoint_every`` steps and ``--resume`` (agent, optimisers, causal tracker, replay
buffer, RNG states, counters); stop signals turned into a checkpoint and a clean stop
(:mod:`~integrations.common.runtime.signals`); and the run's figures at the end, drawn by
the hook its entry point passes (``figures``: :class:`~integrations.common.runtime.console.Figures`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import CheckpointError
from integrations.common.precision import precision_of
from integrations.common.runtime.configs import OnlineConfig, update_start
from integrations.common.runtime.console import Figures, advance_progress, gradient_record, progress_bar, schedule_notes
from integrations.common.runtime.evaluation import evaluate_together
from integrations.common.runtime.resume import NEXT_CHECKPOINT, recover_checkpoints
from integrations.common.runtime.run import TrainingRun
from integrations.common.runtime.signals import interruptible
from integrations.common.runtime.threads import set_threads

__all__ = ["OffPolicyAgent", "run_off_policy", "train_runs", "evaluate_due"]

class OffPolicyAgent(Protocol):
    """What :func:`run_off_policy` needs from an agent."""

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]: ...

    def observe(self, obs: np.ndarray[Any, Any], action: np.ndarray[Any, Any], reward: float, next_obs: np.ndarray[Any, Any],
                terminated: bool, truncated: bool, info: dict[str, Any]) -> None: ...

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One (or more) gradient updates; metrics as floats or 0-dim tensors (read at log time)."""
        ...

    def progress(self) -> dict[str, Any]:
        """Scalars for the bar and the training log; ``"weights"``: the causal weights."""
        ...

    def causal_history(self) -> tuple[list[int], list[list[float]]]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def run_off_policy(
    agent: OffPolicyAgent,
    env: gym.Env,
    eval_env: gym.Env,
    buffer: ReplayBuffer,
    cfg: OnlineConfig,
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
    figures: Figures | None = None,
) -> dict[str, Any]:
    """Train ``agent`` on ``env`` for ``cfg.total_steps`` steps; returns a summary.

    The summary has the last evaluation, the step reached, the run directory and the
    paths of the plots: those ``figures`` drew at the end from the run's logs and the
    agent's causal fits (none without it; the agents' scripts pass
    :func:`integrations.analysis.plots.plot_run`).
    """
    run = TrainingRun(agent, env, eval_env, buffer, cfg, figures=figures)
    return train_runs([run], cfg, act=lambda obs: [agent.act(obs[0])], update=lambda: [agent.update(buffer)],
                      on_checkpoint=on_checkpoint)[0]


def train_runs(
    runs: list[TrainingRun],
    cfg: OnlineConfig,
    act: Callable[[list[np.ndarray[Any, Any]]], list[np.ndarray[Any, Any]]],
    update: Callable[[], Sequence[Mapping[str, Any]]],
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
    act_eval: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]] | None = None,
) -> list[dict[str, Any]]:
    """The off-policy loop over one run (:func:`run_off_policy`) or the members of a
    population in lockstep: each step, every run acts (random for the first
    ``learning_starts`` steps, else ``act`` of all their observations), steps its
    environment and stores the transition; then ``update()`` (once ``update_after`` steps
    are stored, ``updates_per_step`` times) returns each run's metrics; then each run does
    its episode bookkeeping and logs; then the evaluations that are due; checkpoints of
    every run when due. ``cfg`` gives the shared schedule (steps, cadences, threads, the
    bar's label). Returns each run's summary.

    ``act_eval``: every run's deterministic action for its observation, in one call. When
    given and every run's evaluation is due at once (the ``eval_every`` cadence of runs
    in lockstep), the runs are evaluated together (:func:`evaluate_together`: one call per
    evaluation step for all of them); otherwise each run by itself (:func:`evaluate`).
    """
    threads = set_threads(cfg.threads, cfg)
    precision = precision_of(cfg).record()  # what --precision auto chose for the agents (said when they were built)
    for run in runs:
        if threads.auto:  # what --threads auto chose, in config.json beside the fields
            run.resolved.update(threads=threads.threads, threads_why=threads.why)
        run.resolved.update(precision)
    if len(runs) > 1 and cfg.resume:
        recover_checkpoints([Path(run.cfg.out) / "checkpoint.pt" for run in runs])
    for run in runs:
        run.open(on_checkpoint)
    if len({run.step for run in runs}) > 1:
        raise CheckpointError("the members' checkpoints are at different steps: "
                              + ", ".join(f"{run.ckpt_path}: {run.step}" for run in runs))
    step = runs[0].step

    def checkpoint() -> None:
        if len(runs) == 1:
            runs[0].checkpoint(step)
            return
        # a population commits its members' checkpoints together: all are written next to
        # the old ones first, then renamed over them (recover_checkpoints finishes or undoes
        # a commit that a kill interrupted)
        pending = [run for run in runs if run.saved_at != step]
        for run in pending:
            run.checkpoint(step, path=run.ckpt_path.with_name(NEXT_CHECKPOINT))
        for run in pending:
            os.replace(run.ckpt_path.with_name(NEXT_CHECKPOINT), run.ckpt_path)

    update_after = update_start(cfg)
    for note in schedule_notes(runs[0].agent, runs[0].cfg):
        print(f"note: {note}", file=sys.stderr)
    gradient_line = gradient_record(runs[0].agent)[1]
    if gradient_line:  # the back-ends chosen when the agent was built (config.json: "resolved" -> "gradients")
        print(gradient_line, file=sys.stderr, flush=True)
    bar = progress_bar(cfg, step)
    t0, steps_at_t0 = time.perf_counter(), step

    def sps() -> float:
        return (step - steps_at_t0) / max(time.perf_counter() - t0, 1e-9)

    lead = runs[0]
    with interruptible(checkpoint, bar, _Loggers(runs), lead.ckpt_path) as stop:
        while step < cfg.total_steps:
            if step < cfg.learning_starts:
                actions = [run.random_action() for run in runs]
            else:
                actions = act([run.obs for run in runs])
            for run, action in zip(runs, actions, strict=True):
                run.env_step(action, step)
            step += 1
            if step > update_after:
                for _ in range(cfg.updates_per_step):
                    # an agent that did not update on this call (DrM every update_every
                    # steps) returns {}: the last update's metrics stay the ones logged
                    for run, metrics in zip(runs, update(), strict=True):
                        run.metrics = metrics or run.metrics
            for run in runs:
                run.after_updates(step, sps)
            evaluate_due(runs, step, act_eval)
            if step % cfg.checkpoint_every == 0 or step == cfg.total_steps:
                stop.save()
            advance_progress(bar, step, cfg.total_steps, lead.agent, lead.last_eval, ret=lead.last_return)
            stop.at_step_boundary(step)
    return [run.summary(step) for run in runs]


def evaluate_due(runs: Sequence[TrainingRun], step: int,
                 act_eval: Callable[[Sequence[np.ndarray[Any, Any]]], Sequence[np.ndarray[Any, Any]]] | None) -> None:
    """Run the evaluations due at ``step`` (:meth:`TrainingRun.eval_due`): all runs
    together through ``act_eval`` when every one is due, else one by one."""
    due = [run for run in runs if run.eval_due(step)]
    if not due:
        return
    if act_eval is None or len(due) != len(runs):
        for run in due:
            run.evaluate(step)
        return
    settings = [run.eval_setting() for run in runs]
    for run in runs:
        run.arm_video(step)
    cfg = runs[0].cfg
    results = evaluate_together(act_eval, [env for env, _ in settings], cfg.eval_episodes,
                                [seed for _, seed in settings], cfg.episode_seeding)
    for run, result in zip(runs, results, strict=True):
        run.record_eval(step, result)


class _Loggers:
    """The runs' loggers closed together (what :func:`interruptible` closes)."""

    def __init__(self, runs: list[TrainingRun]) -> None:
        self.runs = runs

    def close(self) -> None:
        for run in self.runs:
            run.logger.close()
