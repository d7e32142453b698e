"""Make an offline dataset with our SAC agent and write it as Minari and D4RL-format files.

Nothing can be downloaded on an offline machine, so this builds the datasets that
``integrations/cql_ace.py`` trains on, in the spirit of D4RL's recipes (Fu et al. 2020):

==========  ========================================================================
``--kind``  what acts
==========  ========================================================================
``random``  uniform random actions (D4RL "random")
``policy``  the SAC policy, sampling from its stochastic actions (D4RL "medium" when
            the policy is partly trained, "expert" when it is trained to the end)
``mixed``   each episode is a random-action episode with probability
            ``--random-fraction``, else a policy episode (a random/medium mixture)
==========  ========================================================================

The policy comes from a checkpoint of ``integrations/sac_ace.py`` (``--checkpoint
runs/sac/checkpoint.pt``) or from a short SAC run made here (``--sac-steps N``). The data
is written as a real Minari dataset (``minari.create_dataset_from_buffers``, under
``$MINARI_DATASETS_PATH``; ``minari.DataCollector`` is not used because it needs jax) and
as a D4RL-format ``.hdf5`` / ``.npz`` file. Reference returns for the normalised score:
D4RL's published ones for the MuJoCo tasks, else ``--ref-min`` / ``--ref-max``.

Example::

    python integrations/make_dataset.py --env HalfCheetah-v5 --kind policy --sac-steps 60000 \\
        --steps 100000 --minari-id ace/halfcheetah/medium-v0 --d4rl-path datasets/halfcheetah-medium.hdf5
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch

if __package__ in (None, ""):  # run as a script: make `integrations` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from integrations.common.checkpoint import load_checkpoint
from integrations.common.config import flag, parse_config, validate
from integrations.common.datasets import OfflineDataset, d4rl_reference_scores, save_d4rl, save_minari
from integrations.common.envs import make_env
from integrations.sac_ace import ALGOS as SAC_ALGOS

__all__ = ["MakeDatasetConfig", "collect", "load_sac_policy", "make_dataset", "main"]

Policy = Callable[[np.ndarray], np.ndarray]


@dataclass
class MakeDatasetConfig:
    """What to collect and where to write it."""

    env: str = flag("HalfCheetah-v5", "environment (an integrations.common.make_env name)")
    kind: Literal["random", "policy", "mixed"] = flag("policy", "who acts: random, policy or mixed")
    steps: int = flag(100_000, "transitions to collect", low=1)
    seed: int = flag(0, "seed of the environment episodes and random actions", low=0, high=2**31 - 1)
    checkpoint: str | None = flag(None, "SAC checkpoint (integrations/sac_ace.py run dir/checkpoint.pt) to act with")
    sac_steps: int = flag(50_000, "without --checkpoint: train SAC for this many environment steps first", low=1)
    sac_algo: str = flag("sac", "variant of integrations/sac_ace.py to train", choices=SAC_ALGOS)
    sac_hidden: int = flag(256, "hidden units of the SAC networks trained here", low=1)
    sac_batch_size: int = flag(256, "minibatch of the SAC trained here", low=1)
    sac_out: str = flag("runs/make_dataset_sac", "run directory of the SAC trained here")
    deterministic: bool = flag(False, "act with the policy's mean action instead of sampling")
    random_fraction: float = flag(0.5, "mixed: probability that an episode uses random actions", low=0.0, high=1.0)
    minari_id: str | None = flag("auto", "Minari dataset id to write ('auto': ace/<env>/<kind>-v0; 'none': skip)")
    d4rl_path: str | None = flag("auto", "D4RL-format .hdf5/.npz file ('auto': datasets/<env>-<kind>.hdf5; 'none': skip)")
    overwrite: bool = flag(False, "replace an existing Minari dataset of the same id")
    ref_min: float | None = flag(None, "reference return of a random policy (default: D4RL's for MuJoCo tasks)", unbounded="a return, any finite value")
    ref_max: float | None = flag(None, "reference return of an expert (default: D4RL's for MuJoCo tasks)", unbounded="a return, any finite value")
    device: str = flag("cpu", "torch device of the policy")
    progress: bool = flag(True, "show progress bars")

    def __post_init__(self) -> None:
        validate(self)


def _slug(env: str) -> str:
    return env.lower().replace("/", "-").rsplit("-v", 1)[0]


def load_sac_policy(checkpoint: str | Path, env: gym.Env, device: str = "cpu") -> Any:
    """The :class:`~integrations.sac_ace.SACAgent` saved in a ``sac_ace.py`` checkpoint.

    The file goes through :func:`~integrations.common.checkpoint.load_checkpoint`, which
    loads it with ``torch.load(weights_only=True)`` and refuses anything that would need
    unpickling code (a checkpoint from elsewhere cannot run code here).

    Raises:
        FileNotFoundError: no such file.
        CheckpointError: the file is not a safe, complete ace-plug checkpoint of an agent.
    """
    from integrations.sac_ace import SACAgent, SACConfig

    state = load_checkpoint(checkpoint, require=("agent", "config"))
    # plain SAC: acting needs neither the causal weights nor the reset (their saved state is ignored)
    saved = {k: v for k, v in state["config"].items() if k in SACConfig.__dataclass_fields__ and k != "algo"}
    cfg = SACConfig(**saved, algo="sac")
    obs_dim = int(np.prod(env.observation_space.shape))
    agent = SACAgent(obs_dim, env.action_space, cfg, torch.device(device))
    agent.load_state_dict(state["agent"])
    return agent


def _train_sac(cfg: MakeDatasetConfig) -> Any:
    from integrations.sac_ace import SACConfig, train

    sac_cfg = SACConfig(
        env=cfg.env, algo=cfg.sac_algo, total_steps=cfg.sac_steps, seed=cfg.seed, out=cfg.sac_out,
        hidden=cfg.sac_hidden, batch_size=cfg.sac_batch_size, learning_starts=min(5_000, max(cfg.sac_steps // 4, 1)),
        eval_every=max(cfg.sac_steps // 5, 1), eval_episodes=3, checkpoint_every=max(cfg.sac_steps // 2, 1),
        causal_sample_size=min(10_000, max(cfg.sac_steps // 4, 100)), causal_interval=min(10_000, max(cfg.sac_steps // 4, 100)),
        device=cfg.device, progress=cfg.progress,
    )
    return train(sac_cfg)["agent"]


def collect(
    env: gym.Env,
    policy: Policy | None,
    steps: int,
    *,
    seed: int = 0,
    random_fraction: float = 0.0,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """Roll out ``steps`` transitions in D4RL's layout.

    Each episode acts with uniform random actions with probability ``random_fraction``
    (always when ``policy`` is None), else with ``policy(obs)``. Episodes are reset with
    seeds ``seed, seed + 1, ...``; the last episode is cut at ``steps`` and marked as a
    timeout. Returns the arrays of :data:`~integrations.common.datasets.D4RL_KEYS`.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(seed)
    space = env.action_space
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(space.shape))
    out = {
        "observations": np.zeros((steps, obs_dim), np.float32), "actions": np.zeros((steps, act_dim), np.float32),
        "rewards": np.zeros(steps, np.float32), "next_observations": np.zeros((steps, obs_dim), np.float32),
        "terminals": np.zeros(steps, np.float32), "timeouts": np.zeros(steps, np.float32),
    }
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=f"collect {env.spec.id if env.spec else ''}", unit="step")
    episode, t = 0, 0
    while t < steps:
        obs, _ = env.reset(seed=seed + episode)
        random_episode = policy is None or rng.random() < random_fraction
        done = False
        while not done and t < steps:
            if random_episode:
                action = rng.uniform(space.low, space.high).astype(np.float32)
            else:
                action = np.asarray(policy(obs), dtype=np.float32)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            out["observations"][t], out["actions"][t], out["rewards"][t] = np.ravel(obs), action, reward
            out["next_observations"][t] = np.ravel(next_obs)
            out["terminals"][t], out["timeouts"][t] = float(terminated), float(truncated and not terminated)
            obs, t = next_obs, t + 1
            done = terminated or truncated
            if bar is not None:
                bar.update(1)
        if not done:
            out["timeouts"][t - 1] = 1.0  # the step budget cut this episode
        episode += 1
    if bar is not None:
        bar.close()
    return out


def make_dataset(cfg: MakeDatasetConfig) -> dict[str, Any]:
    """Collect a dataset as ``cfg`` says and write it; returns the dataset, the Minari id,
    the D4RL path and the mean episode return.

    Example (seconds; needs ``MINARI_DATASETS_PATH`` to point where to write)::

        make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=1000,
                                       minari_id="ace/pendulum/random-v0", d4rl_path="pendulum.npz",
                                       ref_min=-1500, ref_max=-150))
    """
    if not 0.0 <= cfg.random_fraction <= 1.0:
        raise ValueError(f"random_fraction must be in [0, 1], got {cfg.random_fraction}")
    env = make_env(cfg.env, cfg.seed)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise TypeError(f"{cfg.env} has {env.action_space} actions: datasets here are for continuous control")
    policy: Policy | None = None
    algo = "random"
    if cfg.kind != "random":
        agent = load_sac_policy(cfg.checkpoint, env, cfg.device) if cfg.checkpoint else _train_sac(cfg)
        algo = f"SAC ({cfg.checkpoint or f'{cfg.sac_steps} steps of {cfg.sac_algo}'})"

        def policy(obs: np.ndarray) -> np.ndarray:
            return agent.act(obs, deterministic=cfg.deterministic)

    fraction = cfg.random_fraction if cfg.kind == "mixed" else 0.0
    arrays = collect(env, policy, cfg.steps, seed=cfg.seed, random_fraction=fraction, progress=cfg.progress)
    ref = d4rl_reference_scores(cfg.env)
    ref_min = cfg.ref_min if cfg.ref_min is not None else (ref[0] if ref else None)
    ref_max = cfg.ref_max if cfg.ref_max is not None else (ref[1] if ref else None)
    name = f"{_slug(cfg.env)}-{cfg.kind}"
    dataset = OfflineDataset(
        **arrays, name=name, source="ace-plug", env_id=cfg.env, ref_min_score=ref_min, ref_max_score=ref_max,
        action_low=env.action_space.low, action_high=env.action_space.high,
    )
    env.close()
    minari_id = f"ace/{_slug(cfg.env)}/{cfg.kind}-v0" if cfg.minari_id == "auto" else cfg.minari_id
    d4rl_path = f"datasets/{name}.hdf5" if cfg.d4rl_path == "auto" else cfg.d4rl_path
    if minari_id in (None, "none") and d4rl_path in (None, "none"):
        raise ValueError("nothing to write: give --minari-id or --d4rl-path")
    description = f"{cfg.kind} data on {cfg.env} by {algo}, {cfg.steps} steps, seed {cfg.seed}"
    if minari_id not in (None, "none"):
        if cfg.overwrite:
            import minari

            if minari_id in minari.list_local_datasets():
                minari.delete_dataset(minari_id)
        save_minari(dataset, minari_id, algorithm_name=algo, description=description)
    if d4rl_path not in (None, "none"):
        save_d4rl(dataset, d4rl_path)
    returns = dataset.episode_returns()
    return {
        "dataset": dataset, "minari_id": None if minari_id in (None, "none") else minari_id,
        "d4rl_path": None if d4rl_path in (None, "none") else d4rl_path,
        "return_mean": float(np.mean(returns)), "normalized_score": float(np.mean(dataset.normalized_score(returns))),
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    cfg = parse_config(MakeDatasetConfig, argv, description=__doc__.split("\n\n")[0])
    out = make_dataset(cfg)
    ds: OfflineDataset = out["dataset"]
    score = out["normalized_score"]
    print(f"{ds.name}: {len(ds)} transitions, {len(ds.episode_ends())} episodes, mean return "
          f"{out['return_mean']:.1f}" + (f" (normalised {score:.1f})" if math.isfinite(score) else ""))
    if out["minari_id"]:
        print(f"Minari dataset: {out['minari_id']} (load with minari.load_dataset or --env {out['minari_id']})")
    if out["d4rl_path"]:
        print(f"D4RL-format file: {out['d4rl_path']}")
    return out


if __name__ == "__main__":
    main()
