"""ACE in stable-baselines3: change one import, keep SB3's callbacks, logger and save/load.

    python examples/sb3_halfcheetah.py                    # 20,000 steps, about 10 minutes on 2 cores
    python examples/sb3_halfcheetah.py --steps 1000000 --paper   # the paper's settings (N_c = I = 10,000)

It trains ``ACESAC`` on HalfCheetah-v5 with SB3's ``EvalCallback`` and TensorBoard logs
(``ace/causal_weight_i``, ``ace/dormancy``, ``ace/reset/eta`` next to SB3's own), saves
the model, loads it back and evaluates it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script from a checkout
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from ace_plug.sb3 import ACESAC, PAPER_KWARGS


def main(argv: Sequence[str] | None = None) -> float:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sb3_ace")
    p.add_argument("--paper", action="store_true", help="paper hyperparameters and ACE schedules (long runs)")
    args = p.parse_args(argv)

    if args.paper:  # Appendix D: N_c = I = 10,000, reset every 200,000 updates, hidden 512, batch 512
        ace_kwargs: dict = dict(PAPER_KWARGS)
    else:  # ACE schedules scaled to a short run, so that refits and resets do happen
        ace_kwargs = dict(causal_sample_size=5_000, causal_interval=5_000, reset_interval=10_000, reset_start=10_000)
    model = ACESAC("MlpPolicy", args.env, seed=args.seed, verbose=1, tensorboard_log=f"{args.out}/tb", **ace_kwargs)
    eval_cb = EvalCallback(Monitor(gym.make(args.env)), eval_freq=max(args.steps // 5, 1), n_eval_episodes=3,
                           best_model_save_path=args.out, verbose=1)
    model.learn(args.steps, callback=eval_cb)
    print("causal weights:", [round(w, 3) for w in model.ace.weights.tolist()])
    print("soft resets (update, eta):", [(e.update, round(e.eta, 3)) for e in model.ace.history["resets"]])
    model.save(f"{args.out}/acesac")
    model.close()

    loaded = ACESAC.load(f"{args.out}/acesac", device="cpu")  # weights and tracker state come back too
    mean, std = evaluate_policy(loaded, Monitor(gym.make(args.env)), n_eval_episodes=5, deterministic=True)
    print(f"{args.env}: return {mean:.1f} +- {std:.1f} after {args.steps} steps")
    loaded.close()
    return float(mean)


if __name__ == "__main__":
    main()
