"""ACE in a hand-written SAC loop, through one :class:`ace_plug.ACE` object.

What ACE adds to SAC is marked ``# ACE:``:

1. ``ace.observe(obs, action, reward)`` every environment step: the local buffer D_c, and a
   refit of the causal weights ``w`` of the action dimensions on the reward every
   ``causal_interval`` steps (paper Section 3.1, Algorithm 1);
2. ``ace.log_prob(per_dim_log_prob)``, the weighted log-probability ``sum_i w_i log pi(a_i|s)``
   (Eq. 2), replaces SAC's summed log-probability in the critic target, the actor loss and
   the temperature loss;
3. ``ace.after_actor_backward()`` once per update, after the actor's ``backward()`` and
   ``optimizer.step()`` and before the next ``zero_grad()`` (it reads the gradients still in
   ``.grad``): every ``reset_every`` updates the policy's gradient dormancy sets the factor
   of a soft reset (Eq. 4) of the policy, the critics and the target critics.

The bare pieces (:func:`ace_plug.causal_log_prob`, :class:`ace_plug.DormancyGuidedReset`,
:class:`ace_plug.CausalWeightTracker`) do the same one at a time
(``examples/cleanrl_sac_ace.py`` uses them).

The task is :class:`ace_plug.synthetic.SyntheticCausalEnv`: a linear reward with known
per-dimension effects (2.0, 1.25, 0, 0.5 for the 4 action dimensions), so the printed
weights can be checked against the truth: dimension 2 has no effect and gets the smallest
weight. Runs in about a minute on a CPU:  python examples/custom_loop.py
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch
from torch import nn

import ace_plug
from ace_plug.synthetic import SyntheticCausalEnv


def mlp(inp: int, out: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inp, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, out)
    )


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = mlp(obs_dim, 2 * act_dim, hidden)

    def forward(self, obs: torch.Tensor) -> ace_plug.SquashedGaussianSample:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return ace_plug.squashed_gaussian(mean, log_std.clamp(-5.0, 2.0))


class Critic(nn.Module):
    """Two Q-networks (clipped double Q)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.q1 = mlp(obs_dim + act_dim, 1, hidden)
        self.q2 = mlp(obs_dim + act_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, act], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


def main(
    total_steps: int = 6_000,
    random_steps: int = 1_000,
    causal_interval: int = 1_000,
    reset_every: int = 2_000,
    batch_size: int = 128,
    hidden: int = 128,
    seed: int = 0,
    log_every: int = 1_000,
) -> dict[str, object]:
    """Train ACE (SAC + causal weights + soft reset); returns the final numbers."""
    torch.manual_seed(seed)
    torch.set_num_threads(1)  # small networks: one thread is the fastest on a busy CPU
    rng = np.random.default_rng(seed)
    env = SyntheticCausalEnv(state_dim=6, action_dim=4, episode_length=200)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    actor, critic = Actor(obs_dim, act_dim, hidden), Critic(obs_dim, act_dim, hidden)
    critic_target = copy.deepcopy(critic).requires_grad_(False)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    critic_opt = torch.optim.Adam(critic.parameters(), lr=3e-4)
    log_alpha = torch.zeros((), requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=3e-4)
    target_entropy, gamma, polyak = -float(act_dim), 0.99, 0.005
    # ACE: causal weights (refitted on D_c of N_c = causal_interval steps) and the soft reset of actor,
    # critics and target by the actor's gradient dormancy every reset_every updates
    ace = ace_plug.ACE(
        act_dim, actor, actor_opt, others=[(critic, critic_opt, critic_target)],
        causal_sample_size=causal_interval, causal_interval=causal_interval, reset_interval=reset_every, reset_start=0,
    )

    buf_o = np.zeros((total_steps, obs_dim), np.float32)
    buf_a = np.zeros((total_steps, act_dim), np.float32)
    buf_r = np.zeros(total_steps, np.float32)
    buf_o2 = np.zeros((total_steps, obs_dim), np.float32)
    buf_d = np.zeros(total_steps, np.float32)

    obs, _ = env.reset(seed=seed)
    episode_return, returns = 0.0, []
    start = time.perf_counter()
    for t in range(total_steps):
        if t < random_steps:
            action = rng.uniform(-1.0, 1.0, act_dim)
        else:
            with torch.no_grad():
                action = actor(torch.as_tensor(obs, dtype=torch.float32)).action.numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        ace.observe(obs, action, reward)  # ACE: D_c; new weights every causal_interval steps
        buf_o[t], buf_a[t], buf_r[t], buf_o2[t], buf_d[t] = obs, action, reward, next_obs, float(terminated)
        episode_return += float(reward)
        obs = next_obs
        if terminated or truncated:
            returns.append(episode_return)
            episode_return = 0.0
            obs, _ = env.reset()

        if t < random_steps:
            continue
        idx = rng.integers(0, t + 1, batch_size)
        o, a, r, o2, d = (torch.as_tensor(x[idx]) for x in (buf_o, buf_a, buf_r, buf_o2, buf_d))
        alpha = log_alpha.exp().detach()

        with torch.no_grad():  # soft target with the causality-aware entropy (operator T_c)
            nxt = actor(o2)
            q1_t, q2_t = critic_target(o2, nxt.action)
            logp_next = ace.log_prob(nxt.log_prob)  # ACE: sum_i w_i log pi(a_i|s') (Eq. 2)
            target = r + gamma * (1.0 - d) * (torch.min(q1_t, q2_t) - alpha * logp_next)
        q1, q2 = critic(o, a)
        critic_loss = ((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean()
        critic_opt.zero_grad()
        critic_loss.backward()
        critic_opt.step()

        pi = actor(o)
        logp = ace.log_prob(pi.log_prob)  # ACE: the same weighted log-prob in the actor loss
        actor_loss = (alpha * logp - torch.min(*critic(o, pi.action))).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        ace.after_actor_backward()  # ACE: after backward() and step(), before the next zero_grad(); resets when due

        alpha_loss = -(log_alpha * (logp.detach() + target_entropy)).mean()  # and in the temperature loss
        alpha_opt.zero_grad()
        alpha_loss.backward()
        alpha_opt.step()
        with torch.no_grad():
            for p, p_t in zip(critic.parameters(), critic_target.parameters(), strict=True):
                p_t.lerp_(p, polyak)

        if (t + 1) % log_every == 0:
            recent = np.mean(returns[-5:]) if returns else float("nan")
            print(
                f"step {t + 1:6d}  return(last 5) {recent:8.1f}  alpha {alpha.item():.3f}  "
                f"weights {[round(float(w), 2) for w in ace.weights]}  "
                f"resets {len(ace.history['resets'])}  {time.perf_counter() - start:5.1f} s",
                flush=True,
            )
    env.close()
    ace.close()
    history = ace.history
    return {
        "returns": returns,
        "weights": ace.weights.cpu().numpy(),
        "effects": ace.causal_tracker.effects,
        "true_effects": env.unwrapped.action_effects,
        "fits": len(history["fits"]),
        "etas": [event.eta for event in history["resets"]],
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = main(total_steps=args.steps, seed=args.seed)
    print("true effects      ", out["true_effects"].tolist())
    print("estimated effects ", np.round(out["effects"], 2).tolist())
    print("causal weights    ", [round(float(w), 3) for w in out["weights"]], f"({out['fits']} fits)")
    print("soft-reset etas   ", [round(e, 3) for e in out["etas"]])
