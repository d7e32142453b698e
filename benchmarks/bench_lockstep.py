"""Where a population's lockstep goes: the update, acting, the members' environment steps,
replay adds, their ``observe`` (the causal tracker's rows) and the bookkeeping.

One ``--population P`` ACE run on HalfCheetah-v5 (64x2, batch 128 by default), in this
process with one torch thread, with each part timed by wrapping it
(``time.perf_counter`` around ``Population.update``, ``Population.act``, every member's
``env.step``, ``ReplayBuffer.add``, ``MemberAgent.observe`` and ``TrainingRun.after_updates``)
over the steps after the first update. It says what the remaining per-member Python of a
population step costs, and so what batching the environment steps or the tracker's rows
could save at most: their share of the lockstep.

Usage::

    python benchmarks/bench_lockstep.py                   # P = 8 and 16, about 2 minutes
    python benchmarks/bench_lockstep.py --quick           # seconds, to a temp folder

Writes ``benchmarks/results/lockstep.md`` and ``lockstep.json`` (``--out`` stem).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from integrations.common import population as popmod  # noqa: E402
from integrations.common.buffer import ReplayBuffer  # noqa: E402
from integrations.common.precision import cpu_model  # noqa: E402
from integrations.common.runtime import run as run_mod  # noqa: E402
from integrations.common.runtime import training as train_mod  # noqa: E402
from integrations.sac_ace import SACConfig, train  # noqa: E402

#: the parts, in the table's order: what each wraps
PARTS = {
    "update": "Population.update (sampling, the fused update, ACE's resets)",
    "act": "Population.act (one batched forward pass and the noise)",
    "env.step": "the members' env.step through our wrappers",
    "buffer.add": "ReplayBuffer.add of each member",
    "observe": "MemberAgent.observe (ACE's causal-tracker row, a refit when due)",
    "bookkeeping": "TrainingRun.after_updates of each member (episode end, logs)",
}


def profile_run(population: int, hidden: int, batch: int, steps: int, warmup: int) -> dict[str, Any]:
    """Seconds per lockstep of each part, after the first update."""
    spent: dict[str, float] = defaultdict(float)
    marks: dict[str, float] = {}
    counting = [False]

    def timed(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*a: Any, **k: Any) -> Any:
            if not counting[0]:
                return fn(*a, **k)
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += time.perf_counter() - t0
        return wrapper

    update = popmod.Population.update

    def first_update(self: popmod.Population) -> Any:
        out = update(self)
        if not counting[0]:
            counting[0] = True
            marks["start"] = time.perf_counter()
        return out

    patches: list[tuple[Any, str, Any]] = []

    def patch(owner: Any, name: str, new: Any) -> None:
        patches.append((owner, name, getattr(owner, name)))
        setattr(owner, name, new)

    opened = run_mod.TrainingRun.open

    def open_(self: run_mod.TrainingRun, *a: Any, **k: Any) -> None:
        opened(self, *a, **k)
        self.env.step = timed("env.step", self.env.step)  # type: ignore[method-assign]

    patch(popmod.Population, "update", timed("update", first_update))
    patch(popmod.Population, "act", timed("act", popmod.Population.act))
    patch(ReplayBuffer, "add", timed("buffer.add", ReplayBuffer.add))
    patch(popmod.MemberAgent, "observe", timed("observe", popmod.MemberAgent.observe))
    patch(run_mod.TrainingRun, "after_updates", timed("bookkeeping", run_mod.TrainingRun.after_updates))
    patch(run_mod.TrainingRun, "open", open_)
    patch(train_mod, "evaluate_due", lambda *a, **k: None)
    patch(run_mod, "final_figures", lambda *a, **k: {})
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = SACConfig(env="HalfCheetah-v5", algo="ace", hidden=hidden, batch_size=batch, total_steps=steps,
                            learning_starts=warmup, seed=0, population=population, out=tmp, progress=False,
                            threads=1, eval_every=10**9, eval_episodes=1, checkpoint_every=10**9,
                            causal_interval=1000, causal_sample_size=1000, reset_interval=500, reset_start=0,
                            log_every=1000)
            train(cfg)
            total = time.perf_counter() - marks["start"]
    finally:
        for owner, name, old in reversed(patches):
            setattr(owner, name, old)
    locksteps = steps - warmup - 1
    per = {name: spent[name] / locksteps for name in PARTS}
    per["rest"] = total / locksteps - sum(per.values())
    return {"P": population, "locksteps": locksteps, "lockstep_s": total / locksteps, "parts_s": per,
            "seed_steps_per_s": population * locksteps / total}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pops", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--steps", type=int, default=1500, help="steps per member (the first --warmup are random)")
    ap.add_argument("--warmup", type=int, default=500)
    ap.add_argument("--quick", action="store_true", help="P = 2, 560 steps, to a temp folder")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "lockstep")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.pops, args.steps = [2], args.warmup + 60
        args.out = Path(tempfile.mkdtemp()) / "lockstep"
    load_before = os.getloadavg()
    rows = []
    for p in args.pops:
        rows.append(profile_run(p, args.hidden, args.batch, args.steps, args.warmup))
        print(f"P={p}: {rows[-1]['lockstep_s'] * 1e3:.2f} ms per lockstep, "
              + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in rows[-1]["parts_s"].items()), flush=True)
    result = {"rows": rows, "hidden": args.hidden, "batch": args.batch, "steps": args.steps, "warmup": args.warmup,
              "load_before": load_before, "load_after": os.getloadavg(), "cpu": cpu_model(), "torch": torch.__version__,
              "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    args.out.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))


def markdown(r: dict[str, Any]) -> str:
    """The results page: one column per P, one row per part (ms per lockstep and share)."""
    rows = r["rows"]
    lines = [
        "# Where a population's lockstep goes",
        "",
        f"`benchmarks/bench_lockstep.py` ({r['date']}, {r['cpu']}, torch {r['torch']}, one thread): one ACE "
        f"population run on HalfCheetah-v5, {r['hidden']}x2 networks, batch {r['batch']}, {r['steps']} steps per "
        f"member ({r['warmup']} random), timed over the steps after the first update, without evaluations. Load "
        f"average before {r['load_before'][0]:.2f}, after {r['load_after'][0]:.2f}.",
        "",
        "| part | " + " | ".join(f"P = {row['P']}: ms per lockstep (share)" for row in rows) + " |",
        "|---|" + "---:|" * len(rows),
    ]
    for name in [*PARTS, "rest"]:
        what = PARTS.get(name, "the loop itself (progress bar, schedule checks)")
        lines.append(f"| {name}: {what} | " + " | ".join(
            f"{row['parts_s'][name] * 1e3:.2f} ({row['parts_s'][name] / row['lockstep_s']:.0%})" for row in rows) + " |")
    lines.append("| **lockstep** | " + " | ".join(f"**{row['lockstep_s'] * 1e3:.2f}** ({row['seed_steps_per_s']:.0f} "
                                                 "seed-steps/s)" for row in rows) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
