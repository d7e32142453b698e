"""CQL vs CQL+ACE on a locally made "medium" HalfCheetah-v5 dataset, at a CPU-sized budget.

1. Make the dataset (skipped when the file exists): train our SAC briefly
   (``--sac-steps``), then collect ``--dataset-steps`` transitions with its stochastic
   policy (D4RL's "medium" recipe), written in D4RL format (and as a Minari dataset).
2. Train ``cql`` and ``cql-ace`` from the same code for ``--cql-steps`` gradient steps on
   each seed, evaluating every ``--eval-every`` gradient steps.
3. Print and write a table (final normalised score: mean and spread over seeds, D4RL's
   HalfCheetah reference returns) to ``benchmarks/results/cql_ace.md`` / ``.json``, and the
   mean learning curves to ``benchmarks/results/cql_ace.png``.

Both variants run side by side in one invocation (the machine is noisy). Example::

    python benchmarks/bench_cql_ace.py --sac-steps 15000 --dataset-steps 30000 --cql-steps 3000 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sac-steps", type=int, default=15_000)
    p.add_argument("--dataset-steps", type=int, default=30_000)
    p.add_argument("--cql-steps", type=int, default=3_000)
    p.add_argument("--eval-every", type=int, default=1_000)
    p.add_argument("--eval-episodes", type=int, default=3)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is fastest on a busy 2-core box)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "_runs" / "cql_ace"))
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "cql_ace"))
    args = p.parse_args(argv)
    out = Path(args.out)
    os.environ.setdefault("MINARI_DATASETS_PATH", str(out / "minari"))
    import torch

    torch.set_num_threads(args.threads)

    from integrations.common.datasets import load_d4rl
    from integrations.common.runlog import read_csv
    from integrations.cql_ace import CQLConfig, train
    from integrations.make_dataset import MakeDatasetConfig, make_dataset

    data = out / "halfcheetah-medium.hdf5"
    t0 = time.perf_counter()
    if not data.is_file():
        made = make_dataset(MakeDatasetConfig(
            env="HalfCheetah-v5", kind="policy", steps=args.dataset_steps, sac_steps=args.sac_steps,
            sac_out=str(out / "sac"), minari_id="ace/halfcheetah/medium-v0", d4rl_path=str(data), overwrite=True,
            progress=False,
        ))
        print(f"dataset: mean return {made['return_mean']:.1f}, normalised {made['normalized_score']:.1f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    dataset = load_d4rl(data)
    behaviour = float(np.mean(dataset.normalized_score(dataset.episode_returns())))
    results: dict[str, dict] = {}
    curves: dict[str, list] = {}
    for algo in ("cql", "cql-ace"):
        finals, runs = [], []
        for seed in args.seeds:
            t = time.perf_counter()
            cfg = CQLConfig(env=str(data), algo=algo, total_steps=args.cql_steps, eval_every=args.eval_every,
                            eval_episodes=args.eval_episodes, checkpoint_every=args.cql_steps, seed=seed,
                            hidden=args.hidden, batch_size=args.batch_size, log_every=max(args.cql_steps // 10, 1),
                            out=str(out / f"{algo}-s{seed}"), progress=False, device="cpu")
            summary = train(cfg, dataset)
            finals.append(summary["last_eval"]["normalized_score"])
            runs.append([(r["step"], r["normalized_score"]) for r in read_csv(Path(summary["out"]) / "eval.csv")])
            print(f"{algo} seed {seed}: normalised score {finals[-1]:.1f} ({time.perf_counter() - t:.0f} s)", flush=True)
        results[algo] = {"final_scores": finals, "mean": float(np.mean(finals)), "std": float(np.std(finals))}
        curves[algo] = runs
    rows = ["| algo | final normalised score (mean ± std over seeds) | per seed |", "|---|---|---|"]
    for algo, r in results.items():
        rows.append(f"| {algo} | {r['mean']:.1f} ± {r['std']:.1f} | {', '.join(f'{s:.1f}' for s in r['final_scores'])} |")
    table = "\n".join(rows)
    command = "python benchmarks/bench_cql_ace.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = (f"# CQL vs CQL+ACE, locally made HalfCheetah-v5 'medium' dataset (CPU budget)\n\n"
            f"Command: `{command}`\n\n"
            f"Dataset: {len(dataset)} transitions from SAC after {args.sac_steps} env steps; behaviour policy's "
            f"normalised score {behaviour:.1f} (D4RL reference returns -280.18 / 12135.0).\n"
            f"CQL: {args.cql_steps} gradient steps, hidden {args.hidden}x3, batch {args.batch_size}, "
            f"{args.eval_episodes} eval episodes, seeds {args.seeds}. Total wall time "
            f"{time.perf_counter() - t0:.0f} s.\n\n{table}\n")
    print(text)
    res = Path(args.results)
    res.parent.mkdir(parents=True, exist_ok=True)
    res.with_suffix(".md").write_text(text)
    res.with_suffix(".json").write_text(json.dumps({"args": vars(args), "behaviour_score": behaviour,
                                                    "results": results, "curves": curves}, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.8))
        for algo, runs in curves.items():
            steps = [s for s, _ in runs[0]]
            scores = np.array([[v for _, v in run] for run in runs])
            m, sd = scores.mean(0), scores.std(0)
            ax.plot(steps, m, marker="o", ms=3, label=algo)
            ax.fill_between(steps, m - sd, m + sd, alpha=0.2)
        ax.axhline(behaviour, color="grey", ls="--", lw=0.8, label="behaviour policy")
        ax.set(xlabel="gradient steps", ylabel="normalised score", title="HalfCheetah-v5 medium (local)")
        ax.legend()
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(res.with_suffix(".png"), dpi=120)
    except ImportError:
        pass
    return results


if __name__ == "__main__":
    main()
