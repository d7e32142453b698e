"""One run's side of the online training loop (:func:`~integrations.common.runtime.training.train_runs`):
a :class:`TrainingRun` holds its agent, environments, replay buffer, configuration and
random streams, and does its part of each step: the environment step and the transition
stored, the episode bookkeeping, the logs (``train.csv``, ``episodes.csv``, ``eval.csv``,
``fits.csv``, ``resets.csv``), its evaluations, its checkpoints and ``--resume``, and its
summary with the figures drawn at the end (by the hook its entry point passes:
:class:`~integrations.common.runtime.console.Figures`).

A resumed run restarts at the checkpoint's step with a fresh episode: the simulator's
internal state cannot be saved for every suite, so the episode running at the crash is
cut there (its transitions stay in the buffer, bootstrapped as a truncation).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from integrations.common.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from integrations.common.runlog import RunLogger, wandb_options
from integrations.common.runtime.console import Figures, causal_summary, end_notes, final_figures, gradient_record
from integrations.common.runtime.evaluation import _success, episode_seed, evaluate
from integrations.common.runtime.resume import check_resume_config, load_into
from integrations.common.runtime.startup import seed_everything

__all__ = ["TrainingRun"]

@dataclass
class TrainingRun:
    """One run's side of :func:`train_runs`: its agent (for acting bookkeeping, logs,
    evaluation and checkpoints), environments, replay buffer, configuration (seed, run
    directory), and how its random streams are seeded, saved and restored.

    The defaults are a ``P = 1`` run's: torch's, numpy's and Python's global generators
    (:func:`seed_everything`, :func:`~integrations.common.checkpoint.rng_state`). A member of
    a population (:mod:`integrations.common.population`) gives its own.
    """

    agent: Any
    env: gym.Env
    eval_env: gym.Env
    buffer: Any
    cfg: Any
    seed_streams: Callable[[int], None] = seed_everything
    rng_get: Callable[[], dict[str, Any]] = rng_state
    rng_set: Callable[[dict[str, Any]], None] = set_rng_state
    #: What the run chose for its user that the configuration's fields do not say (what
    #: ``--threads auto`` and ``--precision auto`` chose, the gradients' back-ends):
    #: ``config.json``'s ``"resolved"`` (absent when empty); the checkpoint keeps it too
    #: (a resumed ``--precision auto`` run is compared by the precision it resolved to).
    resolved: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: What draws the run's figures at its end (:meth:`summary`): none when None.
    figures: Figures | None = None

    def open(self, on_checkpoint: Callable[[dict[str, Any]], None] | None) -> None:
        """Seed, resume from the run's checkpoint when asked, open the logs, first reset.

        Raises:
            ValueError: the training environment's action space is not a ``gymnasium.spaces.Box``.
        """
        if not isinstance(self.env.action_space, gym.spaces.Box):
            raise ValueError(f"the training environment has a non-Box action space {self.env.action_space}; "
                             "the loops act in continuous (Box) action spaces")
        cfg = self.cfg
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.ckpt_path = self.out / "checkpoint.pt"
        self.on_checkpoint = on_checkpoint
        self.seed_streams(cfg.seed)
        self.action_rng = np.random.default_rng(cfg.seed)
        self.step, self.episode, resumed, saved_log_every = 0, 0, False, cfg.log_every
        self.last_eval: dict[str, float] = {}
        if cfg.resume and self.ckpt_path.is_file():
            path = self.ckpt_path
            state = load_checkpoint(path, require=("agent", "buffer", "rng", "action_rng", "step", "episode", "config"))
            check_resume_config(state, cfg, path)
            load_into("agent state", self.agent.load_state_dict, state["agent"], path)
            load_into("replay buffer", self.buffer.load_state_dict, state["buffer"], path)
            load_into("RNG state", self.rng_set, state["rng"], path)
            load_into("action RNG state", lambda s: setattr(self.action_rng.bit_generator, "state", s),
                      state["action_rng"], path)
            self.step, self.episode = int(state["step"]), int(state["episode"])
            self.last_eval = dict(state.get("last_eval", {}))
            resumed = True
            print(f"resuming {path} at step {self.step:,} (episode {self.episode:,}; a fresh episode starts)",
                  flush=True)
            # the interval of the run that wrote the checkpoint decides whether its last row was a
            # partial one (resuming may change --log-every)
            saved_log_every = int(state["config"].get("log_every", cfg.log_every) or cfg.log_every)
        gradients, _ = gradient_record(self.agent)
        if gradients:  # the back-end of each loss of the update, chosen when the agent was built
            self.resolved["gradients"] = gradients
        self.logger = RunLogger(self.out, resume_step=self.step if resumed else None,
                                wandb=wandb_options(cfg, self.resolved))
        if resumed:
            self.logger.drop_partial_row("train", self.step, saved_log_every)
        (self.out / "config.json").write_text(_to_json(cfg, self.resolved))
        self.saved_at = -1
        box = typing.cast(gym.spaces.Box, self.env.action_space)  # checked above
        self.low: np.ndarray[Any, Any]
        self.high: np.ndarray[Any, Any]
        self.low, self.high = box.low, box.high
        self.evaluated_at = -1
        self.obs, _ = self.env.reset(seed=episode_seed(cfg.seed, self.episode, cfg.episode_seeding))
        self.ep_success: bool | None
        self.ep_return, self.ep_len, self.ep_success = 0.0, 0, None
        self.last_return = math.nan
        self.metrics: Mapping[str, Any] = {}
        self.logged_events = _event_counts(self.agent)  # a resumed run's earlier events are logged already

    def checkpoint(self, step: int, path: Path | None = None) -> None:
        """Write the run's checkpoint at ``step`` (once per step) to its ``checkpoint.pt``,
        or to ``path`` (a population's first phase, see :func:`train_runs`)."""
        if self.saved_at == step:  # already written at this step (periodic, then a stop signal)
            return
        state = {
            "agent": self.agent.state_dict(), "buffer": self.buffer.state_dict(), "rng": self.rng_get(),
            "action_rng": self.action_rng.bit_generator.state, "step": step, "episode": self.episode,
            "last_eval": self.last_eval, "config": dataclasses.asdict(self.cfg), "resolved": dict(self.resolved),
        }
        save_checkpoint(self.ckpt_path if path is None else path, state)
        self.saved_at = step
        if self.on_checkpoint is not None:
            self.on_checkpoint(state)

    def random_action(self) -> np.ndarray[Any, Any]:
        action: np.ndarray[Any, Any] = self.action_rng.uniform(self.low, self.high).astype(np.float32)
        return action

    def env_step(self, action: np.ndarray[Any, Any], step: int) -> None:
        """Step the environment, store the transition, feed the agent's ``observe``."""
        next_obs, reward, terminated, truncated, info = self.env.step(action)
        if not np.isfinite(typing.cast(float, reward)):  # gym's SupportsFloat: a Python or numpy number
            raise ValueError(
                f"{self.cfg.env} returned a non-finite reward {reward!r} at step {step}: refusing to "
                "store it (it would turn every value estimate into NaN)"
            )
        self.buffer.add(self.obs, action, reward, next_obs, terminated, truncated)
        self.agent.observe(self.obs, action, float(reward), next_obs, bool(terminated), bool(truncated), info)
        self.ep_return += float(reward)
        self.ep_len += 1
        s = _success(info)
        if s is not None:
            self.ep_success = bool(self.ep_success) or s
        self.obs = next_obs
        self.done = bool(terminated or truncated)

    def after_updates(self, step: int, sps: Callable[[], float]) -> None:
        """End of the step: episode bookkeeping, the training log, an evaluation when due."""
        cfg = self.cfg
        self.log_events(step)
        if self.done:
            self.last_return = self.ep_return
            ep_log = {"return": self.ep_return, "length": self.ep_len}
            if self.ep_success is not None:
                ep_log["success"] = float(self.ep_success)
            self.logger.log("episodes", step, ep_log)
            self.episode += 1
            if cfg.eval_every_episodes and self.episode % cfg.eval_every_episodes == 0:
                self.evaluate(step)  # between training episodes, as the authors' main_causal.py (lines 149-161)
            self.obs, _ = self.env.reset(seed=episode_seed(cfg.seed, self.episode, cfg.episode_seeding))
            self.ep_return, self.ep_len, self.ep_success = 0.0, 0, None
        if step % cfg.log_every == 0 or step == cfg.total_steps:  # the last partial interval too
            self.log_train(step, sps)

    def eval_due(self, step: int) -> bool:
        """Whether the evaluation every ``eval_every`` steps (or the last step's) is due and
        not yet done at ``step`` (:func:`train_runs` runs it after :meth:`after_updates`)."""
        cfg = self.cfg
        on_cadence = (not cfg.eval_every_episodes and step % cfg.eval_every == 0) or step == cfg.total_steps
        return on_cadence and self.evaluated_at != step

    def eval_setting(self) -> tuple[gym.Env, int]:
        """The environment and seed of an evaluation: the evaluation env or, with
        ``eval_on="train"``, the training env; seeds from ``seed + 10,000``, or ``seed``
        itself with fixed seeding."""
        cfg = self.cfg
        env = self.env if cfg.eval_on == "train" else self.eval_env
        return env, cfg.seed if cfg.episode_seeding == "fixed" else cfg.seed + 10_000

    def evaluate(self, step: int) -> None:
        """Evaluate the run's agent (once per step, :meth:`eval_setting`)."""
        if self.evaluated_at == step:
            return
        env, seed = self.eval_setting()
        self.arm_video(step)
        self.record_eval(step, evaluate(self.agent, env, self.cfg.eval_episodes, seed, self.cfg.episode_seeding))

    def arm_video(self, step: int) -> None:
        """With ``--capture-video``: the evaluation about to run at ``step`` records its first
        episode (``<out>/videos/eval-step<step>.mp4``); nothing otherwise."""
        env, _ = self.eval_setting()
        record = getattr(env, "record_next_episode", None)
        if record is not None:
            from integrations.common.envs.video import video_name

            record(video_name(step))

    def record_eval(self, step: int, result: dict[str, float]) -> None:
        """Keep and log the evaluation ``result`` made at ``step``."""
        self.last_eval = result
        self.logger.log("eval", step, result)
        self.evaluated_at = step

    def log_train(self, step: int, sps: Callable[[], float]) -> None:
        """One ``train.csv`` row at ``step``: the last update's metrics and the agent's
        progress (nothing before the first update); every ``log_every`` steps and at the
        last step (the partial interval, which a resumed, longer run drops again:
        :meth:`~integrations.common.runlog.RunLogger.drop_partial_row`)."""
        if self.metrics:
            self.logger.log("train", step, {**self.metrics, **_scalars(self.agent.progress()),
                                            "steps_per_second": sps()})

    def log_events(self, step: int) -> None:
        """Log each causal fit and soft reset at the step it landed: ``fits.csv`` (the fit's
        data step, whether its weights are uniform, the weights ``w_i``) and ``resets.csv``
        (the policy update, its eta and dormancy), so the plots mark every event at its
        true step, not only the ``train.csv`` row after it."""
        fits, resets = _event_counts(self.agent)
        if (fits, resets) == self.logged_events:
            return
        ace = self.agent.ace
        if ace.causal_tracker is not None:
            for rec in ace.causal_tracker.history[self.logged_events[0]:]:
                weights = {f"w_{i}": float(w) for i, w in enumerate(np.asarray(rec.weights).ravel())}
                self.logger.log("fits", step, {"data_step": rec.step, "uniform": float(rec.uniform), **weights})
        if ace.ace_reset is not None:
            for event in ace.ace_reset.history[self.logged_events[1]:]:
                self.logger.log("resets", step, {"update": event.update, "eta": event.eta, "dormancy": event.dormancy})
        self.logged_events = (fits, resets)

    def summary(self, step: int) -> dict[str, Any]:
        plots = final_figures(self.figures, self.out, f"{self.cfg.algo} on {self.cfg.env}, seed {self.cfg.seed}",
                              self.agent)
        return {"step": step, "episodes": self.episode, "last_eval": self.last_eval, "out": str(self.out),
                "plots": plots, "causal_summary": causal_summary(self.agent),
                "notes": end_notes(self.agent, step, self.cfg), "gradients": gradient_record(self.agent)[1]}


def _event_counts(agent: Any) -> tuple[int, int]:
    """``(fits, resets)`` an agent's ACE object has recorded so far; ``(0, 0)`` without one."""
    ace = getattr(agent, "ace", None)
    tracker, reset = getattr(ace, "causal_tracker", None), getattr(ace, "ace_reset", None)
    return (len(tracker.history) if tracker is not None else 0, len(reset.history) if reset is not None else 0)


def _scalars(progress: dict[str, Any]) -> dict[str, float]:
    """Flatten an agent's ``progress()`` for the log: ``weights`` -> ``causal_weight_<i>``."""
    out: dict[str, float] = {}
    for key, value in progress.items():
        if key == "weights":
            out.update({f"causal_weight_{i}": float(w) for i, w in enumerate(np.asarray(value).ravel())})
        elif isinstance(value, (int, float, np.floating, torch.Tensor)):
            out[key] = float(value)
    return out


def _to_json(cfg: Any, resolved: Mapping[str, Any] | None = None) -> str:
    """``config.json``: every field of ``cfg``, and ``"resolved"``: what the run chose for
    its user (absent when nothing was)."""
    import json

    record = dataclasses.asdict(cfg)
    if resolved:
        record["resolved"] = dict(resolved)
    return json.dumps(record, indent=2, default=str)
