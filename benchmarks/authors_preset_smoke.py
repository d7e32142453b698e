"""Smoke run of ``--preset authors`` (issue 30): do the logs show blocking fits, the reset on
the stated update and the authors' evaluation cadence?

Two short runs, each the authors' preset with the overrides a CPU smoke needs (64-unit
layers instead of 1,024, shorter reset and, on Meta-World, causal schedules; everything else
the preset's): HalfCheetah-v5 for 12,000 steps (its 1,000-step episodes: an evaluation after
the 10th episode) and ``metaworld/reach`` for 4,000 steps (200-step episodes: evaluations
every 2,000 steps). From each run's files and agent it reads:

* the causal fits: the step of the data and the step the weights were used from
  (equal: blocking), in the foreground, and their wall time;
* the resets: the 1-based policy update of each, the authors' 0-based update it is
  (``2 (k - 1)`` at policy delay 2) and the environment step it came at (``train.csv``
  with ``--log-every 1``);
* the evaluations: their steps (``eval.csv``) against the training episodes' ends.

Writes ``benchmarks/results/authors_preset_smoke.json`` and prints it::

    python benchmarks/authors_preset_smoke.py [--out runs/authors_smoke]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.common.runlog import read_csv  # noqa: E402
from integrations.sac_ace import SACConfig, train  # noqa: E402

RUNS: dict[str, dict[str, Any]] = {
    # the preset's N_c = I = 10,000: one blocking authors-lingam fit at step 10,000
    "HalfCheetah-v5": dict(total_steps=12_000, reset_interval=2_000, reset_start=1),
    # reach gives dense non-zero rewards from the start; fits every 1,000 steps on 1,000 transitions
    "metaworld/reach": dict(total_steps=4_000, reset_interval=750, reset_start=1, causal_sample_size=1_000,
                            causal_interval=1_000),
}


def smoke(env: str, out: Path, **overrides: Any) -> dict[str, Any]:
    cfg = SACConfig(preset="authors", env=env, hidden=64, algo="ace", seed=0, threads=1, device="cpu", progress=False,
                    log_every=1, checkpoint_every=100_000, out=str(out), **overrides)
    t0 = time.perf_counter()
    summary = train(cfg)
    seconds = time.perf_counter() - t0
    agent = summary["agent"]
    tracker = agent.ace.causal_tracker
    fits = [{"data_step": h.step, "used_from_step": h.applied_step, "background": h.background,
             "seconds": round(h.seconds, 3), "weights": [round(float(w), 3) for w in h.weights]}
            for h in tracker.history]
    train_rows = read_csv(out / "train.csv")
    reset_steps = [int(b["step"]) for a, b in zip(train_rows, train_rows[1:], strict=False)
                   if b.get("reset/count", 0) > a.get("reset/count", 0)]
    resets = [{"policy_update": e.update, "authors_update_0_based": cfg.policy_delay * (e.update - 1),
               "env_step": s, "eta": round(e.eta, 4), "dormancy": round(e.dormancy, 4)}
              for e, s in zip(agent.ace.ace_reset.history, reset_steps, strict=False)]
    episode_ends = [int(r["step"]) for r in read_csv(out / "episodes.csv")]
    evals = [{"step": int(r["step"]), "return_mean": round(r["return_mean"], 2), "length_mean": r["length_mean"]}
             for r in read_csv(out / "eval.csv")]
    return {
        "config": {k: getattr(cfg, k) for k in (
            "preset", "env", "total_steps", "hidden", "layers", "batch_size", "policy_delay", "learning_starts",
            "update_after", "causal_method", "causal_sync", "causal_sample_size", "causal_interval", "tanh_correction",
            "reset_interval", "reset_start", "reset_zero_based", "episode_seeding", "eval_every_episodes", "eval_on",
            "eval_episodes", "max_episode_steps")},
        "updates": {"all": agent.critic_updates, "policy": agent.updates},
        "fits": fits,
        "resets": resets,
        "episodes": len(episode_ends),
        "every_10th_episode_end": episode_ends[9::10],
        "evals": evals,
        "seconds": round(seconds, 1),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None, help="run directories (default: a temporary folder)")
    parser.add_argument("--results", default=str(Path(__file__).resolve().parent / "results" / "authors_preset_smoke.json"))
    parser.add_argument("--envs", nargs="*", default=list(RUNS))
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out or tmp)
        report = {env: smoke(env, root / env.replace("/", "_"), **RUNS[env]) for env in args.envs}
    text = json.dumps(report, indent=1)
    Path(args.results).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
