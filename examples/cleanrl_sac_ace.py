"""SAC with ACE in one file, in the style of CleanRL's single-file agents.

One flat loop, top to bottom: soft actor-critic (Haarnoja et al. 2018) with twin Q
networks, automatic entropy tuning and a delayed policy update, plus ACE (Ji et al.,
ICML 2024, Algorithm 1). The lines that ACE adds are marked ``# ACE:`` (about a dozen):

1. ``VectorCausalWeightTracker`` keeps the local buffer D_c of the vector env and refits
   the causal weights ``w`` of the action dimensions on the reward (Section 3.1, Eq. 1);
2. the actor returns per-dimension log-probabilities and ``causal_log_prob(..., w,
   keepdim=True)`` replaces SAC's summed log-prob, shape ``(B, 1)`` as the Q values, in the
   soft target, the actor loss and the temperature loss (Eq. 2-3);
3. ``DormancyGuidedReset.step()`` runs once per actor update, after its ``backward()`` and
   ``optimizer.step()`` (it reads the gradients still in ``.grad``), and soft resets
   actor, Q networks and target Q networks by the actor's gradient dormancy (Eq. 4).

Run:  python examples/cleanrl_sac_ace.py --env-id HalfCheetah-v5 --total-timesteps 100000
(``--help`` lists every field of ``Args``). Scale ``--reset-interval``/``--reset-start``
and ``--causal-interval`` to the run: the paper's 200,000-update interval never fires in a
shorter run. ``--tensorboard true`` writes CleanRL's scalars (``charts/``, ``losses/``) and
ACE's (``ace/``: the causal weights, the fits, and each soft reset's eta and dormancy) with a
``SummaryWriter`` to ``runs/{run_name}`` (``--log-dir``); ``tensorboard --logdir runs``
shows them (tensorboard comes with the ``[agents]`` extra).
"""

from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import inspect
import itertools
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script from a checkout
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

import ace_plug


@dataclass
class Args:
    exp_name: str = "cleanrl_sac_ace"
    """the name of this experiment (printed with the logs)"""
    seed: int = 1
    """seed of the experiment (python, numpy, torch and the envs)"""
    torch_deterministic: bool = True
    """if toggled, sets `torch.backends.cudnn.deterministic=True`"""
    cuda: bool = True
    """if toggled and CUDA is available, train on the GPU"""
    threads: int = 1
    """torch CPU threads (small networks train fastest on one)"""

    # Algorithm specific arguments
    env_id: str = "HalfCheetah-v5"
    """the id of the gymnasium environment (a Box action space)"""
    total_timesteps: int = 1_000_000
    """total environment steps, all envs together"""
    num_envs: int = 1
    """the number of parallel environments (gym.vector.SyncVectorEnv)"""
    buffer_size: int = 1_000_000
    """the replay memory buffer size"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient (Polyak)"""
    batch_size: int = 256
    """the batch size of samples from the replay memory"""
    learning_starts: int = 5_000
    """timestep to start learning (random actions before it)"""
    policy_lr: float = 3e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-3
    """the learning rate of the Q network optimizer"""
    policy_frequency: int = 2
    """the frequency of training the policy (delayed; that many policy updates each time)"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks"""
    alpha: float = 0.2
    """entropy regularization coefficient (initial value when autotune is on)"""
    autotune: bool = True
    """automatic tuning of the entropy coefficient (target entropy -dim A)"""
    hidden: int = 256
    """units of the two hidden layers of actor and Q networks"""
    tanh_correction: str = "exact"
    """tanh log-det form: "exact" (stable), "epsilon" (log(scale (1 - tanh^2) + 1e-6), CleanRL's numbers) or
    "authors" (the same form with the ACE release's 1e-6)"""
    log_every: int = 1_000
    """print losses, return and causal weights every this many steps (0: never)"""
    tensorboard: bool = False
    """if toggled, write TensorBoard scalars (CleanRL's charts/ and losses/, ACE's ace/) to log_dir/run_name"""
    log_dir: str = "runs"
    """the folder of the TensorBoard runs (one subfolder per run, named as the printed run name)"""
    tensorboard_every: int = 100
    """write the losses and ACE's numbers every this many steps (CleanRL: 100); episode returns at every episode end"""

    # ACE arguments (paper Table: N_c = I = 10,000, reset interval 200,000, tau 0.025, eta_max 0.8)
    causal_sample_size: int = 10_000
    """N_c: transitions in the local buffer D_c of the causal fit"""
    causal_interval: int = 10_000
    """I: environment transitions (all envs) between refits of the causal weights"""
    causal_method: str = "reward-row"
    """estimator of the action->reward effects ("reward-row", "reward-ols", "directlingam", "dagma")"""
    reset_interval: int = 200_000
    """policy updates between soft resets (scale it to the run)"""
    reset_start: int = 5_000
    """no soft reset before this many policy updates"""
    dormancy_tau: float = 0.025
    """gradient dormancy threshold tau (authors' code: 0.05)"""
    eta_max: float = 0.8
    """upper clip of the reset factor eta"""
    eta_min: float = 0.0
    """lower clip of the reset factor eta (authors' code: 0.1)"""


def _field_docs(cls: type) -> dict[str, str]:
    """The string literal under each field of a dataclass (its docstring), by field name."""
    docs: dict[str, str] = {}
    body = ast.parse(inspect.getsource(cls)).body[0].body  # type: ignore[attr-defined]
    for node, nxt in itertools.pairwise(body):
        is_field = isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
        doc = nxt.value.value if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) else None
        if is_field and isinstance(doc, str):
            docs[node.target.id] = doc  # type: ignore[union-attr]
    return docs


def parse_args(argv: Sequence[str] | None = None) -> Args:
    """``Args`` from the command line: one ``--field-name`` flag per field, help = its docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs = _field_docs(Args)
    for f in dataclasses.fields(Args):
        flag, default = "--" + f.name.replace("_", "-"), f.default
        if isinstance(default, bool):
            parser.add_argument(flag, type=lambda s: s.lower() in ("1", "true", "yes"), default=default,
                                metavar="BOOL", help=f"{docs.get(f.name, '')} (default {default})")
        else:
            help_text = f"{docs.get(f.name, '')} (default {default})"
            parser.add_argument(flag, type=type(default), default=default, help=help_text)
    return Args(**vars(parser.parse_args(argv)))


def make_env(env_id: str, seed: int) -> Callable[[], gym.Env]:
    def thunk() -> gym.Env:
        env = gym.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


# ALGO LOGIC: initialize agent here:
class SoftQNetwork(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(obs_dim + act_dim, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.fc1(torch.cat([x, a], 1)))
        x = F.relu(self.fc2(x))
        return self.fc3(x)  # (B, 1)


LOG_STD_MAX, LOG_STD_MIN = 2.0, -5.0


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int, low: np.ndarray, high: np.ndarray,
                 tanh_correction: str = "exact") -> None:
        super().__init__()
        self.fc1 = nn.Linear(obs_dim, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc_mean = nn.Linear(hidden, act_dim)
        self.fc_logstd = nn.Linear(hidden, act_dim)
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))
        self.tanh_correction = tanh_correction

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        mean = self.fc_mean(x)
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # squashed into [min, max]
        return mean, log_std

    def get_action(self, x: torch.Tensor) -> ace_plug.SquashedGaussianSample:
        """(action, per-dimension log-probs (B, A), mean action) of the tanh-squashed Gaussian."""
        mean, log_std = self(x)
        return ace_plug.squashed_gaussian(  # ACE: per-dimension log pi(a_i|s), not their sum
            mean, log_std, self.action_scale, self.action_bias, tanh_correction=self.tanh_correction)


def train(args: Args) -> dict[str, Any]:
    """Run SAC + ACE as configured; returns what a test or a notebook wants to look at."""
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    writer = None
    if args.tensorboard:
        if args.tensorboard_every < 1:
            raise ValueError(f"tensorboard_every must be >= 1, got {args.tensorboard_every}")
        from torch.utils.tensorboard import SummaryWriter  # needs tensorboard (the [agents] extra)

        writer = SummaryWriter(str(Path(args.log_dir) / run_name))
        writer.add_text("args", "  \n".join(f"{f.name} = {getattr(args, f.name)!r}" for f in dataclasses.fields(args)))

    # env setup
    envs = gym.vector.SyncVectorEnv([make_env(args.env_id, args.seed + i) for i in range(args.num_envs)])
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"
    envs = ace_plug.VectorCausalWeightTracker(  # ACE: D_c and the causal weights w, refit every I steps
        envs, sample_size=args.causal_sample_size, interval=args.causal_interval, method=args.causal_method)
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    act_dim = int(np.prod(envs.single_action_space.shape))
    low, high = envs.single_action_space.low, envs.single_action_space.high

    actor = Actor(obs_dim, act_dim, args.hidden, low, high, args.tanh_correction).to(device)
    qf1 = SoftQNetwork(obs_dim, act_dim, args.hidden).to(device)
    qf2 = SoftQNetwork(obs_dim, act_dim, args.hidden).to(device)
    qf1_target, qf2_target = copy.deepcopy(qf1), copy.deepcopy(qf2)
    q_optimizer = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.q_lr)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr)
    ace_reset = ace_plug.DormancyGuidedReset(  # ACE: soft reset of actor, Q nets and targets by the actor's dormancy
        actor, actor_optimizer, others=[(qf1, q_optimizer, qf1_target), (qf2, q_optimizer, qf2_target)],
        interval=args.reset_interval, start=args.reset_start, tau=args.dormancy_tau,
        eta_max=args.eta_max, eta_min=args.eta_min, generator=args.seed)

    # Automatic entropy tuning
    if args.autotune:
        target_entropy = -float(act_dim)
        log_alpha = torch.tensor(float(np.log(args.alpha)), device=device, requires_grad=True)
        alpha = log_alpha.exp().item()
        a_optimizer = torch.optim.Adam([log_alpha], lr=args.q_lr)
    else:
        alpha = args.alpha

    # replay buffer: plain arrays, oldest rows overwritten
    size = min(args.buffer_size, args.total_timesteps)
    rb_obs = np.zeros((size, obs_dim), np.float32)
    rb_next_obs = np.zeros((size, obs_dim), np.float32)
    rb_actions = np.zeros((size, act_dim), np.float32)
    rb_rewards = np.zeros((size, 1), np.float32)
    rb_dones = np.zeros((size, 1), np.float32)
    rb_pos, rb_full = 0, False

    start_time = time.time()
    returns: list[float] = []
    losses: dict[str, list[float]] = {"qf_loss": [], "actor_loss": [], "alpha_loss": []}
    causal_weights = torch.ones(act_dim, device=device)  # ACE: w, all ones until the first fit

    # TRY NOT TO MODIFY: start the game
    obs, _ = envs.reset(seed=args.seed)
    autoreset = np.zeros(args.num_envs, dtype=bool)  # gymnasium's next-step autoreset: that step is no transition
    global_step = 0
    for iteration in range(args.total_timesteps // args.num_envs):
        global_step = (iteration + 1) * args.num_envs
        # ALGO LOGIC: put action logic here
        if global_step <= args.learning_starts:
            actions = envs.action_space.sample()
        else:
            with torch.no_grad():
                obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
                actions = actor.get_action(obs_t).action.cpu().numpy()

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        causal_weights = torch.as_tensor(infos["causal_weights"], device=device)  # ACE: the current w, shape (A,)
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                returns.append(float(infos["episode"]["r"][i]))
                if writer is not None:
                    writer.add_scalar("charts/episodic_return", infos["episode"]["r"][i], global_step)
                    writer.add_scalar("charts/episodic_length", infos["episode"]["l"][i], global_step)

        # TRY NOT TO MODIFY: save data to replay buffer (time-limit truncation is no terminal)
        for i in np.flatnonzero(~autoreset):
            rb_obs[rb_pos], rb_next_obs[rb_pos], rb_actions[rb_pos] = obs[i], next_obs[i], actions[i]
            rb_rewards[rb_pos], rb_dones[rb_pos] = rewards[i], float(terminations[i])
            rb_pos = (rb_pos + 1) % size
            rb_full = rb_full or rb_pos == 0
        autoreset = np.logical_or(terminations, truncations)
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step > args.learning_starts:
            idx = np.random.randint(0, size if rb_full else rb_pos, args.batch_size)
            b_obs, b_next_obs, b_actions, b_rewards, b_dones = (
                torch.as_tensor(x[idx], device=device) for x in (rb_obs, rb_next_obs, rb_actions, rb_rewards, rb_dones))
            with torch.no_grad():
                nxt = actor.get_action(b_next_obs)
                next_log_pi = ace_plug.causal_log_prob(nxt.log_prob, causal_weights, keepdim=True)  # ACE: (B, 1), Eq. 2
                min_qf_next_target = torch.min(qf1_target(b_next_obs, nxt.action), qf2_target(b_next_obs, nxt.action))
                min_qf_next_target = min_qf_next_target - alpha * next_log_pi  # the operator T_c (Eq. 3)
                next_q_value = b_rewards + (1 - b_dones) * args.gamma * min_qf_next_target  # (B, 1)

            qf1_a_values, qf2_a_values = qf1(b_obs, b_actions), qf2(b_obs, b_actions)
            qf_loss = F.mse_loss(qf1_a_values, next_q_value) + F.mse_loss(qf2_a_values, next_q_value)
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            losses["qf_loss"].append(qf_loss.item())

            if global_step % args.policy_frequency == 0:  # TD3-style delayed update
                for _ in range(args.policy_frequency):  # compensate for the delay: as many policy updates
                    pi = actor.get_action(b_obs)
                    log_pi = ace_plug.causal_log_prob(pi.log_prob, causal_weights, keepdim=True)  # ACE: (B, 1)
                    min_qf_pi = torch.min(qf1(b_obs, pi.action), qf2(b_obs, pi.action))
                    actor_loss = (alpha * log_pi - min_qf_pi).mean()
                    actor_optimizer.zero_grad()
                    actor_loss.backward()
                    actor_optimizer.step()
                    event = ace_reset.step()  # ACE: after backward() and step(), before the next zero_grad()
                    if event is not None and event.reset:
                        print(f"step {global_step}: soft reset at policy update {event.update}, "
                              f"dormancy {event.dormancy:.3f}, eta {event.eta:.3f}", flush=True)
                        if writer is not None:
                            writer.add_scalar("ace/reset_eta", event.eta, global_step)
                            writer.add_scalar("ace/reset_dormancy", event.dormancy, global_step)
                    losses["actor_loss"].append(actor_loss.item())

                    if args.autotune:
                        alpha_loss = -(log_alpha * (log_pi.detach() + target_entropy)).mean()  # ACE: weighted log_pi
                        a_optimizer.zero_grad()
                        alpha_loss.backward()
                        a_optimizer.step()
                        alpha = log_alpha.exp().item()
                        losses["alpha_loss"].append(alpha_loss.item())

            # update the target networks
            if global_step % args.target_network_frequency == 0:
                with torch.no_grad():
                    for net, target in ((qf1, qf1_target), (qf2, qf2_target)):
                        for p, p_t in zip(net.parameters(), target.parameters(), strict=True):
                            p_t.lerp_(p, args.tau)

            if writer is not None and global_step % args.tensorboard_every < args.num_envs:
                writer.add_scalar("losses/qf1_values", qf1_a_values.mean().item(), global_step)
                writer.add_scalar("losses/qf2_values", qf2_a_values.mean().item(), global_step)
                writer.add_scalar("losses/qf_loss", losses["qf_loss"][-1], global_step)
                if losses["actor_loss"]:
                    writer.add_scalar("losses/actor_loss", losses["actor_loss"][-1], global_step)
                writer.add_scalar("losses/alpha", alpha, global_step)
                if losses["alpha_loss"]:
                    writer.add_scalar("losses/alpha_loss", losses["alpha_loss"][-1], global_step)
                writer.add_scalar("charts/SPS", int(global_step / (time.time() - start_time)), global_step)

        if writer is not None and global_step % args.tensorboard_every < args.num_envs:
            for i, w in enumerate(envs.causal_weights):  # the causal weights and fits, random steps included
                writer.add_scalar(f"ace/causal_weight_{i}", float(w), global_step)
            writer.add_scalar("ace/causal_fits", len(envs.tracker.history), global_step)
            writer.add_scalar("ace/soft_resets", len(ace_reset.history), global_step)

        if args.log_every and global_step % args.log_every < args.num_envs:
            recent = np.mean(returns[-5:]) if returns else float("nan")
            sps = int(global_step / (time.time() - start_time))
            print(f"{run_name} step {global_step}: return(last 5) {recent:.1f}, alpha {alpha:.3f}, "
                  f"qf_loss {losses['qf_loss'][-1] if losses['qf_loss'] else float('nan'):.3f}, "
                  f"w {[round(float(w), 2) for w in envs.causal_weights]}, resets {len(ace_reset.history)}, "
                  f"SPS {sps}", flush=True)

    tracker = envs.tracker
    envs.close()
    if writer is not None:
        writer.close()
    return {
        "steps": global_step,
        "returns": returns,
        "losses": losses,
        "alpha": alpha,
        "weights": tracker.weights.copy(),
        "fits": len(tracker.history),
        "resets": list(ace_reset.history),
        "policy_updates": ace_reset.updates,
        "run_name": run_name,
    }


if __name__ == "__main__":
    out = train(parse_args())
    print("causal weights:", [round(float(w), 3) for w in out["weights"]], f"({out['fits']} fits)")
    print("soft resets (update, eta):", [(e.update, round(e.eta, 3)) for e in out["resets"]])
