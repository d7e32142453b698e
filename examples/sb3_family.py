"""ACE on the stable-baselines3 family: SAC, TQC, CrossQ, TD3, DDPG, and any algorithm by callback.

    python examples/sb3_family.py --algo tqc                      # ACETQC on Pendulum-v1, 5,000 steps
    python examples/sb3_family.py --algo td3-callback --compare   # TD3 + ACECallback against TD3
    python examples/sb3_family.py --algo crossq --env HalfCheetah-v5 --steps 50000 --compare

Three ways in, one mechanism (``ace_plug.sb3``):

* ``ace(TQC)`` is ``ACETQC`` (also ``ACESAC``, ``ACECrossQ``): the actor's ``action_log_prob``
  is the causality-weighted log-prob (Eq. 2), so the algorithm's own ``train()`` uses it;
* ``ACETD3`` / ``ACEDDPG``: a ``CausalActionNoise`` whose per-dimension std follows the
  causal weights (Gaussian std 0.1 unless you pass a noise), and the soft reset;
* ``ACECallback``: D_c, refits and the reset for any SB3 off-policy algorithm, unchanged.

``--compare`` trains the unwrapped algorithm at the same settings and seed and prints
both evaluation returns (a short run checks that ACE trains like its backbone, not the
paper's gains). Models are saved with SB3's ``save`` (cloudpickle: load only files you trust).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script from a checkout
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import DDPG, SAC, TD3
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise

from ace_plug.sb3 import ACECallback, ace
from integrations.common.envs import make_env

ALGOS: dict[str, type] = {"sac": SAC, "tqc": TQC, "crossq": CrossQ, "td3": TD3, "ddpg": DDPG, "td3-callback": TD3}


def train(algo: str, wrapped: bool, env_id: str, steps: int, seed: int, out: Path,
          ace_options: dict[str, Any] | None = None) -> float:
    """Train one model (``wrapped``: with ACE, ``ace_options`` over the defaults below, e.g.
    ``{"reset": False}``) and return its mean deterministic evaluation return."""
    cls = ALGOS[algo]
    env = make_env(env_id, seed)
    dim = int(np.prod(env.action_space.shape))
    kw: dict[str, Any] = dict(learning_starts=min(1_000, steps // 5), seed=seed, verbose=0)
    if cls in (TD3, DDPG):
        kw["action_noise"] = NormalActionNoise(np.zeros(dim), 0.1 * np.ones(dim))  # ACETD3 makes it causal
    scale = max(steps // 5, 200)  # ACE schedules scaled to the run: refits and resets do happen
    ace_kw: dict[str, Any] = dict(causal_sample_size=scale, causal_interval=scale, reset_interval=2 * scale,
                                  reset_start=2 * scale)
    ace_kw.update(ace_options or {})
    callback = None
    if not wrapped:
        model = cls("MlpPolicy", env, **kw)
    elif algo == "td3-callback":
        model, callback = cls("MlpPolicy", env, **kw), ACECallback(**ace_kw)
    else:
        model = ace(cls)("MlpPolicy", env, **ace_kw, **kw)
    model.learn(steps, callback=callback)
    name = f"{'ace-' if wrapped else ''}{algo}"
    model.save(out / name)
    mean, _ = evaluate_policy(model, Monitor(make_env(env_id, seed + 10_000)), n_eval_episodes=5)
    ace_obj = callback.ace if callback is not None else getattr(model, "ace", None)
    extra = ""
    if ace_obj is not None:
        extra = f"; causal weights {np.round(ace_obj.weights.cpu().numpy(), 3).tolist()}, " \
                f"{len(ace_obj.history['resets'])} resets"
        ace_obj.close()
    print(f"{name}: return {mean:.1f}{extra}", flush=True)
    return float(mean)


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", choices=sorted(ALGOS), default="tqc")
    p.add_argument("--env", default="Pendulum-v1")
    p.add_argument("--steps", type=int, default=5_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sb3_family")
    p.add_argument("--compare", action="store_true", help="also train the unwrapped algorithm")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    returns = {"ace": train(args.algo, True, args.env, args.steps, args.seed, out)}
    if args.compare:
        returns["plain"] = train(args.algo, False, args.env, args.steps, args.seed, out)
    return returns


if __name__ == "__main__":
    main()
