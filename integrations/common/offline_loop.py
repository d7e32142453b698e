"""The offline training loop: gradient steps on a fixed dataset, evaluation in its environment.

:func:`~integrations.common.runtime.training.run_off_policy` interleaves environment steps and updates;
offline RL has no environment steps, so this loop counts **gradient steps** instead. It
shares everything else with the online loop: :func:`~integrations.common.runtime.evaluation.evaluate`
(deterministic episodes), :class:`~integrations.common.runlog.RunLogger` (CSV +
TensorBoard), atomic :func:`~integrations.common.checkpoint.save_checkpoint` and
``--resume``, and the final figures (drawn by the ``figures`` hook its entry point passes).

Every ``eval_every`` gradient steps the policy is evaluated in the dataset's environment
and the mean return is turned into the dataset's normalised score (D4RL convention,
``100 * (R - ref_min) / (ref_max - ref_min)``, see
:meth:`~integrations.common.datasets.OfflineDataset.normalized_score`).

A checkpoint holds the agent, the sampling RNG of the replay buffer (not the data: the
dataset is reloaded from its file, and a fingerprint check refuses to resume on a
different dataset), the global RNG states, the step and the last evaluation. A run resumed
from a checkpoint continues exactly as the uninterrupted run would have: bit for bit, also
after SIGINT, SIGTERM or SIGHUP, which stop the loop at the next gradient-step boundary
after a checkpoint (see :mod:`integrations.common.runtime.signals` for the signals and the exit
status, :mod:`integrations.common.runtime.resume` for the settings a resumed run may change).

A run too short for what was asked says so as the online loop does, with the online
loop's own notes (:func:`~integrations.common.runtime.console.schedule_notes` before the first step,
:func:`~integrations.common.runtime.console.end_notes` in the summary): here every step is one
gradient step from the first, and the causal weights are fitted on the dataset before it,
so what a short run can miss is the soft reset (``--reset-interval``, ``--reset-start``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from integrations.common.precision import precision_of
from integrations.common.runlog import RunLogger, wandb_options
from integrations.common.runtime.configs import RunConfig
from integrations.common.runtime.console import (
    Figures,
    advance_progress,
    causal_summary,
    end_notes,
    final_figures,
    gradient_record,
    progress_bar,
    schedule_notes,
)
from integrations.common.runtime.evaluation import evaluate
from integrations.common.runtime.resume import check_resume_config, load_into
from integrations.common.runtime.signals import interruptible
from integrations.common.runtime.startup import seed_everything
from integrations.common.runtime.threads import set_threads

__all__ = ["OfflineAgent", "run_offline", "offline_schedule_notes", "offline_end_notes"]


class OfflineAgent(Protocol):
    """What :func:`run_offline` needs from an agent."""

    def act(self, obs: np.ndarray[Any, Any], deterministic: bool = False) -> np.ndarray[Any, Any]: ...

    def update(self, buffer: ReplayBuffer) -> dict[str, Any]:
        """One gradient step; metrics as floats or 0-dim tensors (read at log time)."""
        ...

    def progress(self) -> dict[str, Any]: ...

    def causal_history(self) -> tuple[list[int], list[list[float]]]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def _floats(metrics: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items()}


def _as_online(cfg: RunConfig) -> SimpleNamespace:
    """The schedule of an offline run as the online notes read one: updates from the first
    step (no random start), one per step, every one a policy update unless the config has a
    ``policy_delay``."""
    return SimpleNamespace(total_steps=cfg.total_steps, learning_starts=0, update_after=0, updates_per_step=1,
                           policy_delay=getattr(cfg, "policy_delay", 1))


def _fitted_on_the_dataset(agent: Any) -> Any:
    """The agent as the online notes read it, without its D_c: an offline agent fits its causal
    weights on a subset of the dataset before its first gradient step, so "no causal fit can
    happen (D_c cannot fill)" never applies; its reset schedule is read as it is."""
    ace = getattr(agent, "ace", None)
    if ace is None:
        return agent
    return SimpleNamespace(ace=SimpleNamespace(causal_tracker=None, ace_reset=ace.ace_reset, history=ace.history,
                                               updates=ace.updates))


def offline_schedule_notes(agent: Any, cfg: RunConfig) -> list[str]:
    """What an offline run of ``cfg.total_steps`` gradient steps cannot do, said before it
    starts: :func:`~integrations.common.runtime.console.schedule_notes` of its schedule (in practice:
    no soft reset, when the first is due after the last step). Empty when all can happen.

    Example:
        >>> from ace_plug import DormancyGuidedReset
        >>> agent = SimpleNamespace(ace=SimpleNamespace(ace_reset=DormancyGuidedReset(
        ...     SimpleNamespace(), interval=500, start=500), causal_tracker=object(), history={"resets": []}, updates=0))
        >>> offline_schedule_notes(agent, RunConfig(total_steps=400))
        ['no soft reset can happen: the first is due at policy update 500 (--reset-interval 500, --reset-start 500) and the run makes at most 400']
        >>> offline_schedule_notes(agent, RunConfig(total_steps=500))
        []
    """
    return schedule_notes(_fitted_on_the_dataset(agent), _as_online(cfg))


def offline_end_notes(agent: Any, step: int, cfg: RunConfig) -> list[str]:
    """The end-of-run lines on what did not happen (no gradient step, no soft reset):
    :func:`~integrations.common.runtime.console.end_notes` of the offline schedule."""
    return end_notes(_fitted_on_the_dataset(agent), step, _as_online(cfg))


def run_offline(
    agent: OfflineAgent,
    buffer: ReplayBuffer,
    eval_env: gym.Env | None,
    cfg: RunConfig,
    normalized_score: Callable[[float], float] = lambda r: math.nan,
    dataset_fingerprint: str | None = None,
    record: Mapping[str, Any] | None = None,
    figures: Figures | None = None,
) -> dict[str, Any]:
    """Train ``agent`` for ``cfg.total_steps`` gradient steps on ``buffer``; returns a summary.

    Args:
        agent: an :class:`OfflineAgent`.
        buffer: the dataset as a :class:`ReplayBuffer` (filled once, never added to).
        eval_env: the environment to evaluate in, or None to skip evaluation.
        cfg: the shared flags (``total_steps`` = gradient steps, ``eval_every``,
            ``eval_episodes``, ``checkpoint_every``, ``log_every``, ``resume``, ``out``,
            ``progress``, ``seed``).
        normalized_score: maps a mean evaluation return to the dataset's normalised score.
        dataset_fingerprint: saved in checkpoints; resuming with another one is an error.
        record: more entries of ``config.json`` beside the config's fields (what the script
            chose for the run: the dataset's provenance, defaults it filled in); a key may
            not be a field name.
        figures: draws the run's figures at the end from its logs and the agent's causal fits
            (``"plots"`` of the summary; none without it):
            :func:`integrations.analysis.plots.plot_run`, which :mod:`integrations.cql_ace` passes.

    Before the first step, :func:`offline_schedule_notes` are printed to stderr as
    ``note: ...`` lines (as the online loop does).

    Returns:
        ``{"step", "last_eval", "out", "plots", "causal_summary", "notes"}``; ``last_eval``
        has ``return_mean``, ``return_std``, ``length_mean``, ``success_rate``,
        ``normalized_score`` and ``normalized_score_std``; ``notes``:
        :func:`offline_end_notes` (printed by :func:`~integrations.common.runtime.console.print_summary`).
    """
    if len(buffer) == 0:
        raise ValueError("the dataset buffer is empty")
    config = dataclasses.asdict(cfg)
    clash = sorted(set(record or {}) & set(config))
    if clash:
        raise ValueError(f"record may not hold config fields ({clash}): config.json has them already")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    seed_everything(cfg.seed)
    threads = set_threads(cfg.threads, cfg)  # --threads auto: sized by the config's networks, said on stderr
    step, resumed = 0, False
    last_eval: dict[str, float] = {}
    if cfg.resume and ckpt_path.is_file():
        state = load_checkpoint(ckpt_path, require=("agent", "buffer_rng", "rng", "step", "config"))
        if dataset_fingerprint is not None and state.get("dataset") not in (None, dataset_fingerprint):
            raise ValueError(
                f"{ckpt_path} was trained on dataset {state['dataset']!r}, not {dataset_fingerprint!r}: "
                "refusing to resume on other data (use another --out)"
            )
        check_resume_config(state, cfg, ckpt_path)
        load_into("agent state", agent.load_state_dict, state["agent"], ckpt_path)
        load_into("buffer RNG state", lambda s: setattr(buffer.rng.bit_generator, "state", s), state["buffer_rng"],
                   ckpt_path)
        load_into("RNG state", set_rng_state, state["rng"], ckpt_path)
        step, last_eval = int(state["step"]), dict(state.get("last_eval", {}))
        resumed = True
    gradients, gradient_line = gradient_record(agent)
    resolved = ({"threads": threads.threads, "threads_why": threads.why} if threads.auto else {}) | (
        precision_of(cfg).record()) | ({"gradients": gradients} if gradients else {})  # --precision auto's choice
    logger = RunLogger(out, resume_step=step if resumed else None, wandb=wandb_options(cfg, resolved))
    if resumed:  # the previous run's last, partial interval: this run goes on past it
        logger.drop_partial_row("train", step, cfg.log_every)
    chosen = {"resolved": resolved} if resolved else {}
    if gradient_line:
        print(gradient_line, file=sys.stderr, flush=True)
    (out / "config.json").write_text(json.dumps({**config, **dict(record or {}), **chosen}, indent=2, default=str))

    saved_at = -1

    def checkpoint() -> None:
        nonlocal saved_at
        if saved_at == step:  # already written at this step (periodic, then a stop signal)
            return
        save_checkpoint(ckpt_path, {
            "agent": agent.state_dict(), "buffer_rng": buffer.rng.bit_generator.state, "rng": rng_state(),
            "step": step, "last_eval": last_eval, "config": dataclasses.asdict(cfg), "dataset": dataset_fingerprint,
            "resolved": resolved,
        })
        saved_at = step

    def run_eval() -> dict[str, float]:
        assert eval_env is not None  # called only when there is one
        ev = evaluate(agent, eval_env, cfg.eval_episodes, cfg.seed + 10_000)
        score = float(normalized_score(ev["return_mean"]))
        ev["normalized_score"] = score
        ev["normalized_score_std"] = abs(float(normalized_score(ev["return_mean"] + ev["return_std"])) - score)
        return ev

    for note in offline_schedule_notes(agent, cfg):
        print(f"note: {note}", file=sys.stderr)
    bar = progress_bar(cfg, step, unit="update", label=Path(cfg.env).name)
    t0, steps_at_t0 = time.perf_counter(), step
    with interruptible(checkpoint, bar, logger, ckpt_path, unit="gradient step") as stop:
        while step < cfg.total_steps:
            metrics = agent.update(buffer)
            step += 1
            if step % cfg.log_every == 0 or step == cfg.total_steps:  # the last partial interval too
                ups = (step - steps_at_t0) / max(time.perf_counter() - t0, 1e-9)
                logger.log("train", step, {**_floats(metrics), "updates_per_second": ups})
            if eval_env is not None and (step % cfg.eval_every == 0 or step == cfg.total_steps):
                last_eval = run_eval()
                logger.log("eval", step, last_eval)
            if step % cfg.checkpoint_every == 0 or step == cfg.total_steps:
                stop.save()
            advance_progress(bar, step, cfg.total_steps, agent, last_eval)
            stop.at_step_boundary(step)
    plots = final_figures(figures, out, f"{cfg.algo} on {Path(cfg.env).name}, seed {cfg.seed}", agent)
    return {"step": step, "last_eval": last_eval, "out": str(out), "plots": plots,
            "causal_summary": causal_summary(agent), "notes": offline_end_notes(agent, step, cfg),
            "gradients": gradient_line}

