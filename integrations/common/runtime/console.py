"""What a run says on the console and in its summary: the live progress bar
(:func:`progress_bar`, :func:`progress_postfix`, :func:`advance_progress`), the notes on what
a run cannot do or did not do (:func:`schedule_notes` before it starts, :func:`end_notes` at
its end), the end-of-run lines (:func:`print_summary`, :func:`causal_summary`) and its
figures (:func:`final_figures`).

The figures come through a hook: the runtime does not draw (it never imports
:mod:`integrations.analysis`); the agents' entry points pass a :class:`Figures` callable,
:func:`integrations.analysis.plots.plot_run`, which draws a run directory's
``learning_curve.png``, ``causal_weights.png`` and ``dormancy.png`` from its CSV logs and its
agent's causal fits.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from integrations.common.backends import GradientPlan
from integrations.common.runtime.configs import RunConfig, update_start

__all__ = ["progress_bar", "progress_postfix", "advance_progress", "first_reset_update", "schedule_notes", "end_notes",
           "print_summary", "causal_summary", "Figures", "final_figures"]


class Figures(Protocol):
    """The end-of-run figures of a run: ``figures(run_dir, title=..., causal_history=...)``
    draws them from the files the run wrote in ``run_dir`` (its CSV logs) and from the
    agent's ``causal_history()`` (``(steps, weights)`` of its causal fits, None when the
    agent has none to give), and returns ``{name: path}`` of the figures drawn
    (:func:`integrations.analysis.plots.plot_run` is one)."""

    def __call__(self, run_dir: Path, *, title: str,
                 causal_history: tuple[Sequence[float], Sequence[Sequence[float]]] | None = None,
                 ) -> Mapping[str, str | os.PathLike[str]]: ...


def final_figures(figures: Figures | None, run_dir: Path, title: str, agent: Any = None) -> dict[str, str]:
    """The figures ``figures`` draws of the finished run in ``run_dir`` with ``agent``'s
    ``causal_history()`` (a summary's ``"plots"``: name -> path); none without a hook, or
    when it needs matplotlib (the optional ``plots`` extra) and that is not installed.

    Example:
        >>> final_figures(None, Path("runs/x"), "ace on Pendulum-v1")
        {}
        >>> final_figures(lambda run_dir, title, causal_history: {"curve": run_dir / "curve.png"}, Path("runs/x"), "t")
        {'curve': 'runs/x/curve.png'}
    """
    if figures is None:
        return {}
    history = agent.causal_history() if hasattr(agent, "causal_history") else None
    try:
        drawn = figures(run_dir, title=title, causal_history=history)
    except ImportError:  # matplotlib is the optional `plots` extra
        return {}
    return {name: str(path) for name, path in drawn.items()}


def _format_weights(weights: Any) -> str:
    w = np.asarray(weights, dtype=float).ravel()
    shown = " ".join(f"{x:.2f}" for x in w[:8])
    return f"[{shown}{' …' if w.size > 8 else ''}]"


def progress_bar(cfg: RunConfig, step: int, unit: str = "step", label: str | None = None) -> Any:
    """The live tqdm bar of a loop (None with ``--no-progress``), ``"<algo> <label or env>"``."""
    if not cfg.progress:
        return None
    from tqdm.auto import tqdm

    desc = f"{cfg.algo} {cfg.env if label is None else label}"
    return tqdm(total=cfg.total_steps, initial=step, desc=desc, unit=unit, dynamic_ncols=True, smoothing=0.05)


def progress_postfix(progress: dict[str, Any], last_eval: dict[str, float], **head: float) -> dict[str, str]:
    """The bar's postfix: the loop's own numbers ``head`` (one decimal), the last evaluation
    (normalised score where there is one, return, success rate where known), then the
    agent's ``progress()`` (causal weights as ``w=[...]``, floats to 3 significant digits).

    Example:
        >>> progress_postfix({"weights": [1.5, 0.5], "alpha": 0.25}, {"return_mean": -3.14, "success_rate": math.nan}, ret=2.0)
        {'ret': '2.0', 'eval': '-3.1', 'w': '[1.50 0.50]', 'alpha': '0.25'}
    """
    post = {k: f"{v:.1f}" for k, v in head.items()}
    if last_eval:
        if "normalized_score" in last_eval:
            post["score"] = f"{last_eval['normalized_score']:.1f}"
        post["eval"] = f"{last_eval['return_mean']:.1f}"
        if math.isfinite(last_eval.get("success_rate", math.nan)):
            post["succ"] = f"{last_eval['success_rate']:.2f}"
    extra = {k: v for k, v in progress.items() if not k.startswith("causal/")}  # the log's, not the bar's
    if "weights" in extra:
        post["w"] = _format_weights(extra.pop("weights"))
    post.update({k: (f"{v:.3g}" if isinstance(v, float) else str(v)) for k, v in extra.items()
                 if not (isinstance(v, float) and math.isnan(v))})  # e.g. reset/last_eta before a reset
    return post


def advance_progress(bar: Any, step: int, total: int, agent: Any, last_eval: dict[str, float], **head: float) -> None:
    """Advance ``bar`` (None: no bar) by one step; every 50 steps and at ``total``, refresh
    its :func:`progress_postfix` (``agent.progress()`` is read only then)."""
    if bar is None:
        return
    bar.update(1)
    if step % 50 == 0 or step == total:
        bar.set_postfix(progress_postfix(agent.progress(), last_eval, **head), refresh=False)


def first_reset_update(interval: int, start: int) -> int:
    """The first policy update at which a 1-based reset schedule of ``interval`` and ``start``
    is due: :meth:`ace_plug.DormancyGuidedReset.first_due` of such a schedule.

    Example:
        >>> first_reset_update(3_000, 3_000), first_reset_update(200_000, 5_000), first_reset_update(40, 100)
        (3000, 200000, 120)
    """
    from ace_plug.dormancy import first_due_update

    return first_due_update(interval, start)


def schedule_notes(agent: Any, cfg: Any) -> list[str]:
    """What a run cannot do within ``cfg.total_steps``, said before it starts: no update
    (learning starts at or after the last step), no causal fit (D_c cannot fill), no soft
    reset (the first is due after the run's last policy update). Empty when all can happen.

    Policy updates are counted as at most ``updates_per_step`` per step after the first
    update, divided by ``policy_delay`` where the agent has one, so a note is given only
    when even that upper bound falls short.
    """
    total, start = int(cfg.total_steps), update_start(cfg)
    notes: list[str] = []
    if start >= total:
        notes.append(f"no gradient update can happen: updates start after step {start} (--learning-starts / "
                     f"--update-after) and the run ends at step {total} (--total-steps)")
    ace = getattr(agent, "ace", None)
    tracker = getattr(ace, "causal_tracker", None)
    if tracker is not None and tracker.warmup > total:
        notes.append(f"no causal fit can happen: the first needs {tracker.warmup} transitions in D_c "
                     f"(--causal-sample-size) and the run makes {total}; the weights stay 1")
    reset = getattr(ace, "ace_reset", None)
    if reset is not None:
        updates = max(0, total - start) * int(getattr(cfg, "updates_per_step", 1)) // int(getattr(cfg, "policy_delay", 1))
        first = int(reset.first_due())  # the reset's own schedule (1- or 0-based count)
        if first > updates:
            notes.append(f"no soft reset can happen: the first is due at policy update {first} (--reset-interval "
                         f"{reset.interval}, --reset-start {reset.start}) and the run makes at most {updates}")
    return notes


def end_notes(agent: Any, step: int, cfg: Any) -> list[str]:
    """The end-of-run lines on what did not happen: no gradient update, no soft reset."""
    notes: list[str] = []
    if step <= update_start(cfg):
        notes.append(f"no gradient update was made: updates start after step {update_start(cfg)}, the run ended "
                     f"at step {step}; the policy is its initial one")
    ace = getattr(agent, "ace", None)
    reset = getattr(ace, "ace_reset", None)
    if reset is not None and ace is not None and not ace.history["resets"]:
        first = int(reset.first_due())  # the reset's own schedule (1- or 0-based count)
        notes.append(f"no soft reset happened: the first is due at policy update {first}, the run made {ace.updates}")
    return notes


def gradient_record(agent: Any) -> tuple[dict[str, str], str | None]:
    """``config.json``'s ``"gradients"`` (loss -> its back-end) and the line said at the start
    and the end of a run (:class:`integrations.common.backends.GradientPlan`); empty and None
    for an agent without a plan."""
    plan = getattr(agent, "plan", None)
    if not isinstance(plan, GradientPlan):  # a population member's view: its agent's
        plan = getattr(getattr(agent, "agent", None), "plan", None)
    if not isinstance(plan, GradientPlan):
        return {}, None
    record = plan.record()
    return record, (plan.note() if record else None)


def print_summary(summary: dict[str, Any], run: str, unit: str = "step") -> dict[str, Any]:
    """Print a script's end-of-run lines (last evaluation, where the files are); returns ``summary``.

    Shared by every agent's ``main`` and by both loops' summaries: the success rate is shown
    where the environment reports one, the normalised score where the run has one (offline).

    Example:
        >>> _ = print_summary({"step": 10, "last_eval": {"return_mean": -3.14, "success_rate": 0.5},
        ...                    "out": "runs/x", "plots": {"learning_curve": "runs/x/learning_curve.png"}}, "ace on Pendulum-v1")
        <BLANKLINE>
        finished ace on Pendulum-v1 at step 10: eval return -3.1, success 0.50
        logs, checkpoint and plots in runs/x/: learning_curve.png
    """
    ev = summary["last_eval"]
    line = f"\nfinished {run} at {unit} {summary['step']}: eval return {ev.get('return_mean', math.nan):.1f}"
    if math.isfinite(ev.get("success_rate", math.nan)):
        line += f", success {ev['success_rate']:.2f}"
    if "normalized_score" in ev:
        line += f", normalised score {ev['normalized_score']:.1f}"
    print(line)
    if summary.get("gradients"):
        print(summary["gradients"])
    for note in summary.get("notes", []):
        print(note)
    if summary.get("causal_summary"):
        print(summary["causal_summary"])
    print(f"logs, checkpoint and plots in {summary['out']}/: " + ", ".join(Path(p).name for p in summary["plots"].values()))
    return summary


def causal_summary(agent: Any) -> str | None:
    """The end-of-run line of an agent's causal weights, "k of n fits gave uniform weights
    (s skipped)" (:meth:`ace_plug.ACE.causal_summary`); None for an agent without them."""
    ace = getattr(agent, "ace", None)
    return ace.causal_summary() if ace is not None else None

