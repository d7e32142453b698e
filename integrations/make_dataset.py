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
runs/sac/checkpoint.pt``) or from a SAC run made here first (``--sac-steps N``, 50,000 by
default: tens of minutes on a CPU; ``--kind random`` needs none and takes seconds). The data
is written as a real Minari dataset (``minari.create_dataset_from_buffers``, under
``$MINARI_DATASETS_PATH``; ``minari.DataCollector`` is not used because it needs jax) and
as a D4RL-format ``.hdf5`` / ``.npz`` file. Reference returns for the normalised score:
D4RL's published ones for the MuJoCo tasks, else ``--ref-min`` / ``--ref-max``.

Names: ``--minari-id auto`` (the default) writes ``ace/<env>/<kind>-v0``
(:func:`~integrations.common.datasets.made_dataset_id`: ``ace/halfcheetah/policy-v0`` for the
defaults), and ``--d4rl-path auto`` ``datasets/<env>-<kind>.hdf5``; the last line printed
is the ``cql_ace.py`` command that trains on what was written, and ``cql_ace.py`` names this
command when it is asked for a Minari id that is not there. Minari and ``.hdf5`` files need
the ``[offline]`` extra (``pip install -e '.[offline]'``): without it, ``auto`` skips the
Minari dataset and writes ``datasets/<env>-<kind>.npz`` instead, saying so; a Minari id or
an ``.hdf5`` path asked for explicitly is refused before anything is collected.

``python integrations/cql_ace.py`` with no ``--env`` needs none of this: its dataset,
``random:HalfCheetah-v5``, is what ``--kind random --steps 20000 --seed 0`` collects, made
and cached by :func:`~integrations.common.datasets.random_dataset` on first use.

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
from integrations.common.datasets import (
    OfflineDataset,
    collect,
    d4rl_reference_scores,
    made_dataset_id,
    save_d4rl,
    save_minari,
)
from integrations.common.envs import make_env
from integrations.sac_ace import ALGOS as SAC_ALGOS

__all__ = ["MakeDatasetConfig", "collect", "load_sac_policy", "make_dataset", "main"]

Policy = Callable[[np.ndarray], np.ndarray]


@dataclass
class MakeDatasetConfig:
    """What to collect and where to write it."""

    env: str = flag("HalfCheetah-v5", "environment (an integrations.common.make_env name)")
    kind: Literal["random", "policy", "mixed"] = flag("policy", "who acts: random, policy (trains SAC first unless "
                                                                "--checkpoint) or mixed")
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
    minari_id: str | None = flag("auto", "Minari dataset id to write ('auto': ace/<env>/<kind>-v0, skipped without "
                                         "Minari; 'none': skip)")
    d4rl_path: str | None = flag("auto", "D4RL-format .hdf5/.npz file ('auto': datasets/<env>-<kind>.hdf5, .npz "
                                         "without h5py; 'none': skip)")
    overwrite: bool = flag(False, "replace an existing Minari dataset of the same id")
    ref_min: float | None = flag(None, "reference return of a random policy (default: D4RL's for MuJoCo tasks)", unbounded="a return, any finite value")
    ref_max: float | None = flag(None, "reference return of an expert (default: D4RL's for MuJoCo tasks)", unbounded="a return, any finite value")
    device: str = flag("cpu", "torch device of the policy")
    progress: bool = flag(True, "show progress bars")

    def __post_init__(self) -> None:
        validate(self)


def _slug(env: str) -> str:
    return made_dataset_id(env, "x").split("/")[1]


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _targets(cfg: MakeDatasetConfig) -> tuple[str | None, str | None, list[str]]:
    """The Minari id and D4RL path to write (None: skip) and what ``auto`` gave up for a
    missing extra. An explicit target whose package is missing raises ``ImportError`` (one
    line, before anything is collected)."""
    extra = "pip install -e '.[offline]'"
    notes: list[str] = []
    minari_id = None if cfg.minari_id in (None, "none") else cfg.minari_id
    if minari_id == "auto":
        minari_id = made_dataset_id(cfg.env, cfg.kind)
        if not _have("minari"):
            notes.append(f"Minari is not installed ({extra}): the Minari dataset {minari_id} is skipped")
            minari_id = None
    elif minari_id is not None and not _have("minari"):
        raise ImportError(f"--minari-id {minari_id}: writing a Minari dataset needs Minari, which the [offline] extra "
                          f"installs: {extra} (or pip install minari); or write only a .npz file (--minari-id none)")
    d4rl_path = None if cfg.d4rl_path in (None, "none") else cfg.d4rl_path
    if d4rl_path == "auto":
        suffix = ".hdf5" if _have("h5py") else ".npz"
        if suffix == ".npz":
            notes.append(f"h5py is not installed ({extra}): the D4RL-format file is a .npz")
        d4rl_path = f"datasets/{_slug(cfg.env)}-{cfg.kind}{suffix}"
    elif d4rl_path is not None and Path(d4rl_path).suffix.lower() in (".hdf5", ".h5") and not _have("h5py"):
        raise ImportError(f"--d4rl-path {d4rl_path}: .hdf5/.h5 files need h5py, which the [offline] extra installs: "
                          f"{extra} (or pip install h5py); a .npz path needs nothing more")
    if minari_id is None and d4rl_path is None:
        raise ValueError("nothing to write: give --minari-id or --d4rl-path" + (f" ({notes[0]})" if notes else ""))
    return minari_id, d4rl_path, notes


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
    minari_id, d4rl_path, notes = _targets(cfg)  # a missing extra is refused before anything is collected
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    env = make_env(cfg.env, cfg.seed)
    if not isinstance(env.action_space, gym.spaces.Box):
        raise TypeError(f"{cfg.env} has {env.action_space} actions: datasets here are for continuous control")
    policy: Policy | None = None
    algo = "random"
    if cfg.kind != "random":
        if not cfg.checkpoint:
            print(f"training SAC ({cfg.sac_algo}) for {cfg.sac_steps} environment steps to act with (--sac-steps; "
                  "--checkpoint uses a trained one, --kind random needs none)", file=sys.stderr)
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
    description = f"{cfg.kind} data on {cfg.env} by {algo}, {cfg.steps} steps, seed {cfg.seed}"
    if minari_id is not None:
        if cfg.overwrite:
            import minari

            if minari_id in minari.list_local_datasets():
                minari.delete_dataset(minari_id)
        save_minari(dataset, minari_id, algorithm_name=algo, description=description)
    if d4rl_path is not None:
        save_d4rl(dataset, d4rl_path)
    returns = dataset.episode_returns()
    return {
        "dataset": dataset, "minari_id": minari_id, "d4rl_path": d4rl_path,
        "return_mean": float(np.mean(returns)), "normalized_score": float(np.mean(dataset.normalized_score(returns))),
    }


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The command line: a missing extra ends the command with one line (exit status 1)."""
    cfg = parse_config(MakeDatasetConfig, argv, description=__doc__.split("\n\n")[0])
    try:
        out = make_dataset(cfg)
    except ImportError as exc:
        if "[offline]" not in str(exc):
            raise
        sys.exit(f"make_dataset.py: error: {exc}")
    ds: OfflineDataset = out["dataset"]
    score = out["normalized_score"]
    print(f"{ds.name}: {len(ds)} transitions, {len(ds.episode_ends())} episodes, mean return "
          f"{out['return_mean']:.1f}" + (f" (normalised {score:.1f})" if math.isfinite(score) else ""))
    if out["minari_id"]:
        print(f"Minari dataset: {out['minari_id']} (load with minari.load_dataset or --env {out['minari_id']})")
    if out["d4rl_path"]:
        print(f"D4RL-format file: {out['d4rl_path']}")
    print(f"train CQL+ACE on it: python integrations/cql_ace.py --env {out['minari_id'] or out['d4rl_path']}")
    return out


if __name__ == "__main__":
    main()
