"""The README's "three calls" loop, complete: SAC with twin critics plus ACE in three places.

The README shows the part between the ``[start:three-calls]`` and ``[end:three-calls]``
markers (``tests/test_examples.py`` checks that it is this text, and runs this file). What
comes before it sets up the task, the networks' classes and a replay buffer; the part
itself builds the networks, the :class:`ace_plug.ACE` object and runs the loop:

1. ``ace.observe(obs, action, reward)`` every environment step (D_c, refits of ``w``, Eq. 1);
2. ``ace.log_prob(per_dim_log_prob)`` instead of ``log_prob.sum(-1)`` in the soft target,
   the actor loss and the temperature loss (Eq. 2-3);
3. ``ace.after_actor_backward()`` after the actor's ``optimizer.step()`` (Eq. 4).

Twin critics: ``q1`` and ``q2`` are separate networks with their own target copies; both
go to ``others``, so a soft reset blends each of them and its target. One optimiser steps
both; a reset clears its state for the reset network's parameters only.

The task is :class:`ace_plug.synthetic.SyntheticCausalEnv` (reward effects 2.0, 0.5, 0 of
the 3 action dimensions), so the weights printed at the end can be checked against the
truth. Runs in under a minute on a CPU:  python examples/three_calls.py
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import torch
from torch import nn

from ace_plug import ACE, squashed_gaussian
from ace_plug.synthetic import SyntheticCausalEnv


def mlp(inp: int, out: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, out))


class Actor(nn.Module):
    """``obs -> (mean, log_std)`` of a tanh-squashed Gaussian, one per action dimension."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim, 2 * action_dim, hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(-5.0, 2.0)


class QNet(nn.Module):
    """One critic, ``Q(obs, action)`` of shape ``(B,)``."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim + action_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat([obs, action], dim=-1)).squeeze(-1)


class Buffer:
    """A replay buffer of plain arrays: ``add`` one transition, ``sample`` a batch of tensors."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int, seed: int) -> None:
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.size, self.rng = 0, np.random.default_rng(seed)

    def add(self, obs: np.ndarray, action: np.ndarray, reward: float, next_obs: np.ndarray, done: bool) -> None:
        i = self.size % len(self.reward)
        self.obs[i], self.action[i], self.reward[i], self.next_obs[i], self.done[i] = obs, action, reward, next_obs, done
        self.size += 1

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        idx = self.rng.integers(0, min(self.size, len(self.reward)), batch_size)
        return tuple(torch.as_tensor(x[idx]) for x in (self.obs, self.action, self.reward, self.next_obs, self.done))


def main(
    total_steps: int = 3_000,
    random_steps: int = 500,
    causal_interval: int = 1_000,
    reset_interval: int = 1_000,
    reset_start: int = 1_000,
    batch_size: int = 64,
    hidden: int = 64,
    seed: int = 0,
) -> dict[str, object]:
    """Train SAC + ACE on the synthetic task; returns what a test checks."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = SyntheticCausalEnv(state_dim=4, action_dim=3, episode_length=200)
    obs_dim, action_dim = env.observation_space.shape[0], env.action_space.shape[0]
    buffer = Buffer(total_steps, obs_dim, action_dim, seed)
    gamma, polyak, lr = 0.99, 0.005, 1e-3

    # --8<-- [start:three-calls]
    actor = Actor(obs_dim, action_dim, hidden)                  # obs -> (mean, log_std)
    q1, q2 = QNet(obs_dim, action_dim, hidden), QNet(obs_dim, action_dim, hidden)  # twin critics
    q1_target, q2_target = copy.deepcopy(q1), copy.deepcopy(q2)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=lr)
    q_opt = torch.optim.Adam([*q1.parameters(), *q2.parameters()], lr=lr)
    log_alpha = torch.zeros((), requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=lr)
    target_entropy = -float(action_dim)

    ace = ACE(action_dim, actor, actor_opt,
              others=[(q1, q_opt, q1_target), (q2, q_opt, q2_target)],  # both critics, each with its target
              causal_sample_size=causal_interval, causal_interval=causal_interval,  # N_c, I (paper: 10,000)
              reset_interval=reset_interval, reset_start=reset_start)  # choose both for your run length

    obs, _ = env.reset(seed=seed)
    for step in range(total_steps):
        if step < random_steps:
            action = rng.uniform(-1.0, 1.0, action_dim)
        else:
            with torch.no_grad():
                action = squashed_gaussian(*actor(torch.as_tensor(obs, dtype=torch.float32))).action.numpy()
        next_obs, reward, terminated, truncated, info = env.step(action)
        ace.observe(obs, action, reward)                        # ACE 1: D_c; refits w every I steps (Eq. 1)
        buffer.add(obs, action, reward, next_obs, terminated)
        obs = env.reset()[0] if terminated or truncated else next_obs
        if step < random_steps:
            continue

        o, a, r, o2, done = buffer.sample(batch_size)
        alpha = log_alpha.exp().detach()
        with torch.no_grad():                                   # the soft target (operator T_c, Eq. 3)
            a2, per_dim_log_prob2, _ = squashed_gaussian(*actor(o2))
            log_prob2 = ace.log_prob(per_dim_log_prob2)         # ACE 2: sum_i w_i log pi(a_i|s') (Eq. 2)
            target = r + gamma * (1.0 - done) * (torch.min(q1_target(o2, a2), q2_target(o2, a2)) - alpha * log_prob2)
        q_loss = ((q1(o, a) - target) ** 2).mean() + ((q2(o, a) - target) ** 2).mean()
        q_opt.zero_grad()
        q_loss.backward()
        q_opt.step()

        a_pi, per_dim_log_prob, _ = squashed_gaussian(*actor(o))
        log_prob = ace.log_prob(per_dim_log_prob)               # ACE 2: the same, (B,), in the actor loss
        actor_loss = (alpha * log_prob - torch.min(q1(o, a_pi), q2(o, a_pi))).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        ace.after_actor_backward()                              # ACE 3: dormancy; soft reset when due (Eq. 4)

        alpha_loss = -(log_alpha * (log_prob.detach() + target_entropy)).mean()  # and in the temperature loss
        alpha_opt.zero_grad()
        alpha_loss.backward()
        alpha_opt.step()
        with torch.no_grad():
            for net, net_target in ((q1, q1_target), (q2, q2_target)):
                for p, p_target in zip(net.parameters(), net_target.parameters(), strict=True):
                    p_target.lerp_(p, polyak)
    ace.close()                                                 # stops a background fit worker, if any
    # --8<-- [end:three-calls]
    env.close()
    return {
        "updates": ace.updates,  # policy updates, one after_actor_backward() each
        "weights": ace.weights.numpy(),
        "true_effects": env.action_effects,
        "fits": len(ace.history["fits"]),
        "resets": list(ace.history["resets"]),
        "summary": ace.causal_summary(),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3_000)
    parser.add_argument("--seed", type=int, default=0)
    cli = parser.parse_args()
    torch.set_num_threads(1)  # small networks: one thread is the fastest
    out = main(total_steps=cli.steps, seed=cli.seed)
    print("true effects  ", np.asarray(out["true_effects"]).tolist())
    print("causal weights", [round(float(w), 3) for w in out["weights"]], f"({out['fits']} fits)")
    print("soft resets   ", [(e.update, round(e.eta, 3)) for e in out["resets"]])  # type: ignore[attr-defined]
    print(out["summary"])
