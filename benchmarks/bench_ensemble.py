"""Critic-ensemble benchmark for REDQ (issue 5, "Performance").

Critic updates per second of the batched
:class:`integrations.common.networks.EnsembleCritic` (N = 10 members in one module, one
batched matmul per layer, one Adam) against N separate ``nn.Sequential`` critics
(:func:`integrations.common.networks.mlp`) updated in a Python loop with one Adam each, as
the REDQ release does. Both sides are timed side by side in ONE process with interleaved
repetitions (A, B, A, B, ...), so machine load hits both alike; only the ratio is meaningful.

Two workloads per network size:

* ``step``: forward of the N critics on a minibatch, sum of the members' MSE to a fixed
  target, backward, optimiser step.
* ``redq``: REDQ's whole critic update (``integrations.redq_ace.REDQAgent.critic_step``
  without the policy sample): the in-target min over M = 2 randomly drawn target critics
  (the ensemble evaluates all N targets and picks M; the loop evaluates only the M drawn),
  the ``step`` above, then Polyak on all N targets.

Sizes: HalfCheetah-v5 (17 observations, 6 actions); REDQ's 256x2 networks at batch 256,
and smaller ones, where per-layer work is small and Python/dispatch overhead dominates.

Usage::

    python benchmarks/bench_ensemble.py                       # ~3-5 minutes on 2 busy cores
    python benchmarks/bench_ensemble.py --sizes 256x256 64x64 --rounds 5 --threads 1 2

Writes ``benchmarks/results/ensemble.md`` and ``ensemble.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from integrations.common.networks import EnsembleCritic, mlp, soft_update  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
OBS_DIM, ACTION_DIM, GAMMA, POLYAK, LR = 17, 6, 0.99, 0.005, 3e-4


def _data(batch: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(batch, OBS_DIM, generator=g), "act": torch.rand(batch, ACTION_DIM, generator=g) * 2 - 1,
        "next_obs": torch.randn(batch, OBS_DIM, generator=g), "next_act": torch.rand(batch, ACTION_DIM, generator=g) * 2 - 1,
        "rew": torch.randn(batch, generator=g), "target": torch.randn(batch, generator=g),
    }


def build_ensemble(n: int, m: int, hidden: int, batch: int, workload: str, seed: int) -> Callable[[], None]:
    """One update of the batched ensemble (see the module docstring)."""
    torch.manual_seed(seed)
    critic = EnsembleCritic(OBS_DIM, ACTION_DIM, n, (hidden, hidden))
    target_net = EnsembleCritic(OBS_DIM, ACTION_DIM, n, (hidden, hidden)).requires_grad_(False)
    target_net.load_state_dict(critic.state_dict())
    opt = torch.optim.Adam(critic.parameters(), lr=LR)
    d = _data(batch, seed)
    rng = torch.Generator().manual_seed(seed)

    def update() -> None:
        if workload == "redq":
            with torch.no_grad():
                idx = torch.randperm(n, generator=rng)[:m]
                q_next = target_net(d["next_obs"], d["next_act"], members=idx).min(dim=0).values
                y = d["rew"] + GAMMA * q_next
        else:
            y = d["target"]
        q = critic(d["obs"], d["act"])  # (N, B)
        loss = 0.5 * ((q - y.unsqueeze(0)) ** 2).mean(dim=1).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if workload == "redq":
            soft_update(target_net, critic, POLYAK)

    return update


def build_loop(n: int, m: int, hidden: int, batch: int, workload: str, seed: int) -> Callable[[], None]:
    """One update of N separate ``nn.Sequential`` critics in a loop, one Adam each (REDQ release)."""
    torch.manual_seed(seed)
    critics = [mlp(OBS_DIM + ACTION_DIM, 1, (hidden, hidden)) for _ in range(n)]
    targets: list[nn.Module] = [mlp(OBS_DIM + ACTION_DIM, 1, (hidden, hidden)).requires_grad_(False) for _ in range(n)]
    for c, t in zip(critics, targets, strict=True):
        t.load_state_dict(c.state_dict())
    opts = [torch.optim.Adam(c.parameters(), lr=LR) for c in critics]
    d = _data(batch, seed)
    x = torch.cat([d["obs"], d["act"]], dim=-1)
    x_next = torch.cat([d["next_obs"], d["next_act"]], dim=-1)
    rng = torch.Generator().manual_seed(seed)

    def update() -> None:
        if workload == "redq":
            with torch.no_grad():
                idx = torch.randperm(n, generator=rng)[:m].tolist()
                q_next = torch.stack([targets[i](x_next).squeeze(-1) for i in idx]).min(dim=0).values
                y = d["rew"] + GAMMA * q_next
        else:
            y = d["target"]
        loss = sum(0.5 * ((c(x).squeeze(-1) - y) ** 2).mean() for c in critics)
        for o in opts:
            o.zero_grad(set_to_none=True)
        loss.backward()
        for o in opts:
            o.step()
        if workload == "redq":
            for t, c in zip(targets, critics, strict=True):
                soft_update(t, c, POLYAK)

    return update


def _rate(update: Callable[[], None], seconds: float) -> float:
    """Updates per second over at least ``seconds`` (and at least 3 updates)."""
    count, t0 = 0, time.perf_counter()
    while True:
        update()
        count += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds and count >= 3:
            return count / elapsed


def flops_per_update(n: int, m: int, hidden: int, batch: int, workload: str) -> float:
    """Matmul FLOPs of one update: forward of N critics (2 B sum_l in_l out_l each), backward
    twice that; ``redq`` adds the forward of the M target critics. Equal on both sides."""
    fwd = 2 * batch * ((OBS_DIM + ACTION_DIM) * hidden + hidden * hidden + hidden)
    return 3 * n * fwd + (m * fwd if workload == "redq" else 0)


def bench(n: int, m: int, hidden: int, batch: int, workload: str, threads: int, rounds: int, seconds: float) -> dict[str, Any]:
    torch.set_num_threads(threads)
    sides = {"ensemble": build_ensemble(n, m, hidden, batch, workload, 0), "loop": build_loop(n, m, hidden, batch, workload, 0)}
    for update in sides.values():  # warm-up: allocator, Adam state, first-call overheads
        for _ in range(3):
            update()
    rates: dict[str, list[float]] = {k: [] for k in sides}
    ratios: list[float] = []
    for _ in range(rounds):
        r = {k: _rate(u, seconds) for k, u in sides.items()}
        for k, v in r.items():
            rates[k].append(v)
        ratios.append(r["ensemble"] / r["loop"])
    return {
        "critics": n, "target_critics": m, "hidden": hidden, "batch": batch, "workload": workload, "threads": threads,
        "ensemble_updates_per_s": statistics.median(rates["ensemble"]), "loop_updates_per_s": statistics.median(rates["loop"]),
        "ratio_median": statistics.median(ratios), "ratio_min": min(ratios), "ratio_max": max(ratios),
        "gflop_per_update": flops_per_update(n, m, hidden, batch, workload) / 1e9,
        "rates": rates, "ratios": ratios,
    }


def _table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| workload | hidden x2 | batch | threads | ensemble upd/s | loop upd/s | ensemble / loop (median) | min-max over rounds | >= 3x "
        "| GFLOP/update | ensemble GFLOP/s | loop GFLOP/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['workload']} | {r['hidden']} | {r['batch']} | {r['threads']} | {r['ensemble_updates_per_s']:.1f} | "
            f"{r['loop_updates_per_s']:.1f} | **{r['ratio_median']:.2f}x** | {r['ratio_min']:.2f}-{r['ratio_max']:.2f} | "
            f"{'yes' if r['ratio_median'] >= 3 else 'no'} | {r['gflop_per_update']:.3f} | "
            f"{r['gflop_per_update'] * r['ensemble_updates_per_s']:.1f} | {r['gflop_per_update'] * r['loop_updates_per_s']:.1f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--critics", type=int, default=10, help="N")
    parser.add_argument("--target-critics", type=int, default=2, help="M")
    parser.add_argument("--sizes", nargs="+", default=["256x256", "128x128", "64x64", "32x32"], help="HIDDENxBATCH")
    parser.add_argument("--workloads", nargs="+", default=["step", "redq"], choices=["step", "redq"])
    parser.add_argument("--threads", type=int, nargs="+", default=[1])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds per side")
    parser.add_argument("--seconds", type=float, default=1.0, help="timing window per side and round")
    parser.add_argument("--note", default="", help="free text recorded with the results")
    parser.add_argument("--out", default=str(RESULTS / "ensemble"), help="results path without suffix")
    args = parser.parse_args(argv)
    rows = []
    for threads in args.threads:
        for size in args.sizes:
            hidden, batch = (int(v) for v in size.split("x"))
            for workload in args.workloads:
                row = bench(args.critics, args.target_critics, hidden, batch, workload, threads, args.rounds, args.seconds)
                rows.append(row)
                print(f"{workload:5s} hidden {hidden:4d} batch {batch:4d} threads {threads}: ensemble "
                      f"{row['ensemble_updates_per_s']:8.1f}/s  loop {row['loop_updates_per_s']:8.1f}/s  "
                      f"ratio {row['ratio_median']:.2f}x ({row['ratio_min']:.2f}-{row['ratio_max']:.2f})", flush=True)
    command = "python benchmarks/bench_ensemble.py " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    meta = {
        "command": command.strip(), "torch": torch.__version__, "python": platform.python_version(),
        "machine": platform.machine(), "cpus": os.cpu_count(), "load_average_at_end": os.getloadavg(),
        "critics": args.critics, "target_critics": args.target_critics, "note": args.note,
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    md = [
        f"# Critic ensemble: batched EnsembleCritic vs {args.critics} nn.Sequential in a loop (CPU)",
        "",
        f"Command: `{meta['command']}`  ",
        f"torch {meta['torch']}, Python {meta['python']}, {meta['cpus']} CPUs ({meta['machine']}), "
        f"load average at the end {', '.join(f'{x:.1f}' for x in meta['load_average_at_end'])}; {meta['time']}.",
        "",
        f"N = {args.critics} critics, M = {args.target_critics} target critics, HalfCheetah sizes (17 + 6 inputs), "
        f"two hidden layers, Adam; {args.rounds} interleaved rounds of {args.seconds:g} s per side, medians.",
        "`step`: forward + loss + backward + Adam. `redq`: the same plus the M-of-N target min and Polyak on all N.",
        "GFLOP/update counts the matmuls (the same on both sides); GFLOP/s = GFLOP/update x updates/s: where both",
        "sides run the matmuls near what one core delivers, batching cannot win much; where the per-layer matmuls are",
        "small, the loop's per-module Python, dispatch and optimiser overhead dominates and the batched module wins.",
        "",
        _table(rows),
        "",
    ]
    if args.note:
        md += [f"Note: {args.note}", ""]
    out.with_suffix(".md").write_text("\n".join(md))
    print(_table(rows))
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")
    return {"meta": meta, "rows": rows}


if __name__ == "__main__":
    main()
