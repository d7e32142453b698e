"""Single-update speed of SAC against today's agent, SB3 and the FLOP limit.

Variants, all on the same pre-filled replay buffer (10,000 random-policy HalfCheetah-v5
transitions, ``bench_throughput.collect_transitions``), HalfCheetah sizes (17 observations,
6 actions), 1 torch thread, measured side by side in ONE process, interleaved (the order
alternates every round), medians over rounds:

* ``today``: ``SACAgent.update`` of this tree (``--algo sac``, SB3's settings:
  ``bench_throughput.our_config``), on its default hand-derived gradients
  (``--gradients auto``: :mod:`integrations.common.analytic`);
* ``today-autograd``: the same agent with ``--gradients autograd`` (``loss.backward()``);
* ``today-compiled``: the same agent with ``--compile on`` (its closed forms compiled by
  inductor: :class:`integrations.common.analytic.Forms`);
* ``standalone-eager``: :class:`StandaloneSAC`, the same update restructured for speed but
  still with ``torch.optim``'s ``step()`` / ``zero_grad()``: Gaussian noise drawn outside the
  losses, causal weights passed as a tensor, the actor and temperature losses differentiated
  by ONE ``backward()``, no autocast / metric bookkeeping;
* ``fast-eager``: that, with :class:`integrations.common.fast.FusedAdamStep` (the fused
  kernel called directly) and :func:`~integrations.common.fast.zero_grad_`;
* ``fast-compiled-target``: ``fast-eager`` with the target value compiled
  (:func:`~integrations.common.fast.compile_or_eager`);
* ``fast-compiled``: ``fast-eager`` with the target value, the critic loss and the actor +
  temperature loss compiled (backward and steps eager);
* ``fast-compiled-noguards``: ``fast-compiled`` run under
  ``torch.compiler.set_stance(skip_guard_eval_unsafe=True)`` (Dynamo's guard checks skipped
  after warm-up: what the guards cost per update; unsafe if shapes or dtypes changed);
* ``sb3``: stable-baselines3's ``SAC.train()`` (``bench_throughput.build_sb3``).

:class:`StandaloneSAC` is this benchmark's stand-in for the agents' fast path until it is
wired into ``integrations/sac_ace.py``: it drives a real ``SACAgent``'s networks, optimisers,
counters and ACE object, and an eager ``learn`` gives the agent's numbers
(``tests/test_fast.py``).

The limit: :func:`integrations.common.fast.update_flops` matmul FLOPs of the update divided
by :func:`~integrations.common.fast.matmul_rate` measured here on the update's own matmul
shapes; "of limit" is limit time / measured time. For a whole run the environment step
(timed here) is added: steps/s bound ``1 / (env step + update)`` at the measured and at
the limit update time.

Compile seconds are those of the first calls with an empty inductor cache (a fresh
``TORCHINDUCTOR_CACHE_DIR``; ``--warm-cache`` keeps the user's); break-even = compile
seconds / (eager - compiled seconds per update), the eager path being ``fast-eager`` for the
standalone variants and ``today`` for ``today-compiled``.

``--agent td3`` / ``--agent redq`` time TD3's and REDQ's ``update`` instead (variants
``today``, ``today-autograd``, ``baseline`` and, for TD3, SB3's ``TD3.train()``; results in
``update_speed_td3`` / ``update_speed_redq``; ``--agent bac`` likewise, ``update_speed_bac``), with their
own FLOP counts (:func:`agent_flops`).

``--baseline-tree PATH`` adds a ``baseline`` variant: ``SACAgent.update`` of another
checkout (e.g. ``git worktree add /tmp/old <commit>``) in a child process that runs in
lockstep with this one (each round asks it for its timing in its turn).

Usage::

    python benchmarks/bench_update.py                      # both sizes, ~10 minutes on a loaded 2-core machine
    python benchmarks/bench_update.py --quick              # smoke test: a tiny size, to a temp folder
    python benchmarks/bench_update.py --profile            # adds torch.profiler's top operators per variant

Writes ``benchmarks/results/update_speed.md`` and ``update_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
for _p in (ROOT, ROOT / "benchmarks"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

from bench_throughput import (  # noqa: E402
    ENV,
    SAC_SETTINGS,
    Transitions,
    build_sb3,
    collect_transitions,
    machine_info,
    our_config,
    sb3_runner,
    update_runner,
)

from integrations.common import fast  # noqa: E402
from integrations.common.buffer import Batch, ReplayBuffer  # noqa: E402
from integrations.common.networks import frozen  # noqa: E402
from integrations.sac_ace import SACAgent  # noqa: E402

try:  # its home in newer trees
    from integrations.common.agent import reset_metrics  # type: ignore[import-not-found, unused-ignore]
except ImportError:
    from integrations.sac_ace import reset_metrics

SIZES: dict[str, tuple[int, int]] = {"64x2/128": (64, 128), "256x2/256": (256, 256)}

#: ``--agent``: the agent whose ``update`` the ``today`` / ``today-autograd`` / ``baseline``
#: variants time: (module, agent class, config class, config settings). SAC's are SB3's
#: (``bench_throughput.our_config``); TD3's are TD3's own (SB3's TD3 defaults too); REDQ's
#: its paper's (N = 10, M = 2, G = 20 critic steps per update). Only SAC has the standalone variants.
AGENTS: dict[str, tuple[str, str, str, dict[str, Any]]] = {
    "sac": ("integrations.sac_ace", "SACAgent", "SACConfig", SAC_SETTINGS),
    "td3": ("integrations.td3_ace", "TD3Agent", "TD3Config", dict(
        algo="td3", layers=2, lr=3e-4, gamma=0.99, polyak=0.005, policy_delay=2, target_noise=0.2,
        target_noise_clip=0.5)),
    "redq": ("integrations.redq_ace", "REDQAgent", "REDQConfig", dict(algo="redq", layers=2)),
    "bac": ("integrations.bac_ace", "BACAgent", "BACConfig", dict(algo="bac", layers=2)),
}
#: variants that exist for every agent (the others are SAC's standalone stand-ins)
ANY_AGENT = ("today", "today-autograd", "today-compiled", "sb3")
VARIANTS = ("today", "today-autograd", "today-compiled", "standalone-eager", "fast-eager", "fast-compiled", "fast-compiled-noguards",
            "fast-compiled-target", "sb3")
COMPILED = {"fast-compiled-target": ("target",), "fast-compiled": ("target", "critic", "actor"),
            "fast-compiled-noguards": ("target", "critic", "actor")}


class StandaloneSAC:
    """``SACAgent.learn`` restructured for speed, on a real agent's state (a benchmark
    stand-in for the wiring of the baseline commit; fp32, one agent, no RND).

    Per update: the two Gaussian noises drawn eagerly in the agent's order (the target's,
    then the actor's: the same random stream), the target value, the critic loss and the
    actor + temperature loss as pure tensor functions (:mod:`integrations.common.fast`),
    optionally compiled; one ``backward()`` for actor and temperature; the agent's ACE hook
    (``after_actor_backward``) between the actor's and the temperature's step, as today;
    Polyak by ``torch._foreach_lerp_``; the agent's counters advanced as its ``learn`` does.

    Args:
        agent: the agent whose networks, optimisers and ACE object are trained.
        direct_steps: :class:`~integrations.common.fast.FusedAdamStep` and
            :func:`~integrations.common.fast.zero_grad_` instead of ``opt.step()`` / ``zero_grad()``.
        compile: which of ``"target"``, ``"critic"``, ``"actor"`` to compile.
        mode: ``torch.compile`` mode.
    """

    def __init__(self, agent: SACAgent, *, direct_steps: bool = True, compile: Sequence[str] = (),
                 mode: str | None = None) -> None:
        if agent.cfg.precision != "fp32" or agent.rnd is not None:
            raise ValueError("StandaloneSAC covers the fp32 update without RND")
        self.agent = agent
        cfg = agent.cfg
        self.gamma, self.tau = cfg.gamma, cfg.polyak
        self.direct = direct_steps
        opts = (agent.critic_opt, agent.actor_opt, agent.alpha_opt)
        self.steps: list[Callable[[], Any]] = ([fast.FusedAdamStep(o) for o in opts] if direct_steps
                                               else [o.step for o in opts])
        self.target_fn = fast.compile_or_eager(self._target, enabled="target" in compile, name="SAC target", mode=mode)
        self.critic_fn = fast.compile_or_eager(self._critic, enabled="critic" in compile, name="SAC critic loss",
                                               mode=mode)
        self.actor_fn = fast.compile_or_eager(self._actor, enabled="actor" in compile, name="SAC actor loss", mode=mode)

    @property
    def compile_seconds(self) -> float:
        """First-call seconds of the compiled functions (0 for eager ones)."""
        return sum(f.first_call_seconds or 0.0 for f in (self.target_fn, self.critic_fn, self.actor_fn)
                   if f.is_compiled)

    def _target(self, next_obs: torch.Tensor, rewards: torch.Tensor, terminated: torch.Tensor, noise: torch.Tensor,
                weights: torch.Tensor, log_alpha: torch.Tensor) -> torch.Tensor:
        a = self.agent
        return fast.sac_target_value(a.actor, a.critic_target, next_obs, rewards, terminated, noise, weights,
                                     log_alpha, self.gamma)

    def _critic(self, obs: torch.Tensor, actions: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return fast.sac_critic_loss(self.agent.critic, obs, actions, target)

    def _actor(self, obs: torch.Tensor, noise: torch.Tensor, weights: torch.Tensor,
               log_alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        a = self.agent
        return fast.sac_actor_loss(a.actor, a.critic, obs, noise, weights, log_alpha, a.target_entropy)

    def _zero(self, opt: torch.optim.Optimizer) -> None:
        if self.direct:
            fast.zero_grad_(p for g in opt.param_groups for p in g["params"])
        else:
            opt.zero_grad(set_to_none=True)

    def learn(self, batch: Batch) -> dict[str, Any]:
        a, cfg = self.agent, self.agent.cfg
        shape = (batch.obs.shape[0], a.action_dim)
        weights = a.ace.weights
        noise_next = torch.randn(shape)  # SACBase.critic_target_value's draw (actor.sample)
        target = self.target_fn(batch.next_obs, batch.rewards, batch.terminated, noise_next, weights, a.log_alpha)
        critic_loss, q_mean = self.critic_fn(batch.obs, batch.actions, target)
        self._zero(a.critic_opt)
        critic_loss.backward()
        self.steps[0]()
        a.critic_updates += 1
        metrics: dict[str, Any] = {"critic_loss": critic_loss.detach(), "q_mean": q_mean}
        if (a.critic_updates - 1) % cfg.policy_delay != 0:
            return metrics
        noise_pi = torch.randn(shape)  # actor_step's draw
        with frozen(a.critic):
            actor_loss, alpha_loss, log_prob = self.actor_fn(batch.obs, noise_pi, weights, a.log_alpha)
        self._zero(a.actor_opt)
        self._zero(a.alpha_opt)
        (actor_loss + alpha_loss if cfg.autotune_alpha else actor_loss).backward()
        self.steps[1]()
        metrics |= {"actor_loss": actor_loss.detach(), "log_prob": log_prob.mean()}
        # reads the actor's .grad (before any zeroing) and advances the policy-update count (agent.updates)
        metrics |= reset_metrics(a.ace.after_actor_backward())
        if cfg.autotune_alpha:
            self.steps[2]()
            metrics["alpha_loss"] = alpha_loss.detach()
        if a.updates % cfg.target_update_interval == 0:
            fast.polyak_(a.critic_target, a.critic, cfg.polyak)
            a.polyak_updates += 1
        return metrics


# ----------------------------------------------------------------------------- builders


def make_agent(data: Transitions, hidden: int, batch: int, seed: int = 0) -> tuple[SACAgent, ReplayBuffer]:
    import gymnasium as gym

    torch.manual_seed(seed)
    space = gym.spaces.Box(-1.0, 1.0, (data.actions.shape[1],), np.float32)
    agent = SACAgent(data.obs.shape[1], space, our_config(seed=seed, hidden=hidden, batch_size=batch),
                     torch.device("cpu"))
    buffer = ReplayBuffer(data.obs.shape[1], data.actions.shape[1], len(data), seed=seed)
    buffer.add(data.obs, data.actions, data.rewards, data.next_obs, data.terminated, data.truncated)
    return agent, buffer


def build_agent(agent_name: str, data: Transitions, hidden: int, batch: int, gradients: str,
                seed: int = 0, compile: str = "off") -> Callable[[int], float]:
    """``run(n) -> seconds`` of ``n`` updates of ``--agent``'s agent (this tree, ``--gradients gradients``,
    ``--compile compile``)."""
    import importlib

    import gymnasium as gym

    module, cls_name, cfg_name, settings = AGENTS[agent_name]
    mod = importlib.import_module(module)
    torch.manual_seed(seed)
    cfg = getattr(mod, cfg_name)(env=ENV, hidden=hidden, batch_size=batch, device="cpu", progress=False, seed=seed,
                                 gradients=gradients, compile=compile, **settings)
    space = gym.spaces.Box(-1.0, 1.0, (data.actions.shape[1],), np.float32)
    agent = getattr(mod, cls_name)(data.obs.shape[1], space, cfg, torch.device("cpu"))
    return update_runner(agent, data, seed)


def build_sb3_td3(data: Transitions, hidden: int, batch: int, seed: int = 0) -> Callable[[int], float]:
    """stable-baselines3 TD3 (policy delay 2, smoothing 0.2 clipped at 0.5) on the same transitions."""
    from stable_baselines3 import TD3

    from integrations.common.envs import make_env

    model = TD3("MlpPolicy", make_env(ENV, seed), learning_rate=3e-4, buffer_size=len(data), learning_starts=0,
                batch_size=batch, tau=0.005, gamma=0.99, policy_delay=2, target_policy_noise=0.2,
                target_noise_clip=0.5, policy_kwargs={"net_arch": [hidden, hidden]}, device="cpu", seed=seed,
                verbose=0)
    return sb3_runner(model, data, batch)


def agent_flops(agent_name: str, hidden: int, batch: int, obs_dim: int = 17, action_dim: int = 6) -> float:
    """Matmul FLOPs of one ``update`` of ``--agent`` (:func:`integrations.common.fast.update_flops`'s count):
    TD3's actor step (every 2nd update) differentiates ``-Q_1`` (one critic) through a
    deterministic actor of ``dim A`` outputs; REDQ's update is 20 critic steps of 10
    critics with 2 target critics each, then one actor step through all 10."""
    if agent_name == "sac":
        return float(fast.update_flops(obs_dim, action_dim, hidden, 2, batch))
    if agent_name == "bac":  # SAC's update, V's step, V(s') and the two target critics on the data's actions
        v_dims = [obs_dim, hidden, hidden, 1]
        return float(fast.update_flops(obs_dim, action_dim, hidden, 2, batch)
                     + fast.mlp_flops(v_dims, batch, weight_grad=True, input_grad=False)
                     + fast.mlp_flops(v_dims, batch, weight_grad=False, input_grad=False, backward=False)
                     + fast.mlp_flops([obs_dim + action_dim, hidden, hidden, 1], batch, weight_grad=False,
                                      input_grad=False, members=2, backward=False))
    actor_out = action_dim if agent_name == "td3" else 2 * action_dim
    actor_dims = [obs_dim, hidden, hidden, actor_out]
    critic_dims = [obs_dim + action_dim, hidden, hidden, 1]
    critics = 2 if agent_name == "td3" else 10
    step = fast.update_flops(obs_dim, action_dim, hidden, 2, batch, critics=critics, policy_update=False,
                             target_critics=2, actor_out=actor_out)
    actor = (fast.mlp_flops(actor_dims, batch, weight_grad=True, input_grad=False)
             + fast.mlp_flops(critic_dims, batch, weight_grad=False, input_grad=True,
                              members=1 if agent_name == "td3" else critics))
    return float(step + 0.5 * actor) if agent_name == "td3" else float(20 * step + actor)


def build_standalone(data: Transitions, hidden: int, batch: int, variant: str,
                     mode: str | None = None) -> tuple[Callable[[int], float], StandaloneSAC]:
    agent, buffer = make_agent(data, hidden, batch)
    sac = StandaloneSAC(agent, direct_steps=variant != "standalone-eager", compile=COMPILED.get(variant, ()),
                        mode=mode)

    def run(n: int) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            sac.learn(buffer.sample(batch))
        return time.perf_counter() - t0

    if variant == "fast-compiled-noguards":
        def run_unguarded(n: int) -> float:
            if sac.compile_seconds == 0.0:  # not warmed up yet: compile with the guards
                return run(n)
            with torch.compiler.set_stance("default", skip_guard_eval_unsafe=True):
                return run(n)
        return run_unguarded, sac
    return run, sac


BASELINE_CHILD = r"""
import sys, time
sys.path.insert(0, {tree!r})
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
import importlib
from integrations.common.buffer import ReplayBuffer
d = np.load({data!r})
hidden, batch = {hidden}, {batch}
module, cls_name, cfg_name, settings = {spec!r}
mod = importlib.import_module(module)
torch.manual_seed(0)
cfg = getattr(mod, cfg_name)(env="HalfCheetah-v5", hidden=hidden, batch_size=batch, device="cpu", progress=False,
                             seed=0, **settings)
agent = getattr(mod, cls_name)(d["obs"].shape[1], gym.spaces.Box(-1.0, 1.0, (d["actions"].shape[1],), np.float32), cfg,
                               torch.device("cpu"))
buf = ReplayBuffer(d["obs"].shape[1], d["actions"].shape[1], len(d["rewards"]), seed=0)
buf.add(d["obs"], d["actions"], d["rewards"], d["next_obs"], d["terminated"], d["truncated"])
print("READY", flush=True)
for line in sys.stdin:
    n = int(line)
    t = time.perf_counter()
    for _ in range(n):
        agent.update(buf)
    print(time.perf_counter() - t, flush=True)
"""


def build_baseline(tree: Path, data: Transitions, hidden: int, batch: int, tmp: Path,
                   agent_name: str = "sac") -> Callable[[int], float]:
    """``--agent``'s ``update`` of the checkout ``tree``, in a child process driven in lockstep."""
    path = tmp / "transitions.npz"
    if not path.exists():
        np.savez(path, **{k: getattr(data, k) for k in ("obs", "actions", "rewards", "next_obs", "terminated",
                                                         "truncated")})
    code = BASELINE_CHILD.format(tree=str(tree), data=str(path), hidden=hidden, batch=batch, spec=AGENTS[agent_name])
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=str(tree))
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=env, cwd=str(tree))
    assert proc.stdin is not None and proc.stdout is not None
    if proc.stdout.readline().strip() != "READY":
        raise RuntimeError(f"the baseline tree {tree} did not start its agent")
    stdin, stdout = proc.stdin, proc.stdout

    def run(n: int) -> float:
        stdin.write(f"{n}\n")
        stdin.flush()
        return float(stdout.readline())

    return run


# ----------------------------------------------------------------------------- limit and profile


def matmul_shapes(hidden: int, batch: int, obs_dim: int = 17, action_dim: int = 6, critics: int = 2,
                  actor_out: int | None = None) -> list[tuple[int, int, int, int]]:
    """The forward matmuls of one actor and one pass of the critic ensemble at this size (members, m, k, n)."""
    out = 2 * action_dim if actor_out is None else actor_out
    return [(1, batch, obs_dim, hidden), (1, batch, hidden, hidden), (1, batch, hidden, out),
            (critics, batch, obs_dim + action_dim, hidden), (critics, batch, hidden, hidden), (critics, batch, hidden, 1)]


def env_step_seconds(steps: int = 2000) -> float:
    """Median seconds of one HalfCheetah-v5 step under random actions (5 blocks)."""
    from integrations.common.envs import make_env

    env = make_env(ENV, 0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (steps, env.action_space.shape[0])).astype(np.float32)
    times = []
    for block in np.array_split(acts, 5):
        t0 = time.perf_counter()
        for a in block:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        times.append((time.perf_counter() - t0) / len(block))
    env.close()
    return statistics.median(times)


def profile_top(run: Callable[[int], float], n: int, rows: int = 8) -> list[dict[str, Any]]:
    """torch.profiler's top operators by self CPU time over ``n`` updates: per update."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run(n)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    calls = sum(e.count for e in events) / n
    out = [{"op": "(all)", "self_ms": total / n / 1e3, "share": 1.0, "calls": calls}]
    out += [{"op": e.key, "self_ms": e.self_cpu_time_total / n / 1e3, "share": e.self_cpu_time_total / total,
             "calls": e.count / n} for e in events[:rows]]
    return out


def loss_agreement(data: Transitions, hidden: int, batch: int, compiled: StandaloneSAC) -> float:
    """Max |compiled - eager| over the three losses on one batch (same agent state)."""
    eager = StandaloneSAC(compiled.agent, compile=())
    buffer = ReplayBuffer(data.obs.shape[1], data.actions.shape[1], len(data), seed=1)
    buffer.add(data.obs, data.actions, data.rewards, data.next_obs, data.terminated, data.truncated)
    b = buffer.sample(batch)
    n = torch.randn(batch, compiled.agent.action_dim)
    w, la = compiled.agent.ace.weights, compiled.agent.log_alpha
    diffs = []
    for s_fn, e_fn, args in ((compiled.target_fn, eager.target_fn, (b.next_obs, b.rewards, b.terminated, n, w, la)),):
        diffs.append(float((s_fn(*args) - e_fn(*args)).abs().max()))
    y = eager.target_fn(b.next_obs, b.rewards, b.terminated, n, w, la)
    diffs.append(float((compiled.critic_fn(b.obs, b.actions, y)[0] - eager.critic_fn(b.obs, b.actions, y)[0]).detach().abs()))
    with frozen(compiled.agent.critic):
        ca, ce = compiled.actor_fn(b.obs, n, w, la), eager.actor_fn(b.obs, n, w, la)
    diffs += [float((x - y_).detach().abs().max()) for x, y_ in zip(ca, ce, strict=True)]
    return max(diffs)


# ----------------------------------------------------------------------------- main


def bench_size(size: str, hidden: int, batch: int, data: Transitions, args: argparse.Namespace,
               tmp: Path) -> dict[str, Any]:
    variants = list(args.variants)
    runners: dict[str, Callable[[int], float]] = {}
    standalone: dict[str, StandaloneSAC] = {}
    compile_s: dict[str, float] = {}
    agent_name = args.agent
    for v in variants:
        if v == "today":
            runners[v] = build_agent(agent_name, data, hidden, batch, "auto")
        elif v == "today-autograd":
            runners[v] = build_agent(agent_name, data, hidden, batch, "autograd")
        elif v == "today-compiled":
            runners[v] = build_agent(agent_name, data, hidden, batch, "auto", compile="on")
            compile_s[v] = runners[v](1)  # the first update compiles
        elif v == "sb3":
            runners[v] = (build_sb3(data, hidden=hidden, batch=batch) if agent_name == "sac"
                          else build_sb3_td3(data, hidden, batch))
        else:
            runners[v], standalone[v] = build_standalone(data, hidden, batch, v, mode=args.mode)
        t0 = time.perf_counter()
        runners[v](args.warmup)  # compiles on the first call
        if v in COMPILED:
            compile_s[v] = standalone[v].compile_seconds
            print(f"  {size} {v}: compiled in {compile_s[v]:.1f} s (first calls), warm-up {time.perf_counter() - t0:.1f} s",
                  flush=True)
    if args.baseline_tree is not None:
        runners["baseline"] = build_baseline(args.baseline_tree, data, hidden, batch, tmp, agent_name)
        runners["baseline"](args.warmup)
    n = args.updates or max(10, int(round(3000 / hidden)))
    ups: dict[str, list[float]] = {v: [] for v in runners}
    rates: list[float] = []  # the matmul rate, measured in every round too (the limit moves with the load)
    shapes = matmul_shapes(hidden, batch, critics=10 if agent_name == "redq" else 2,
                           actor_out=6 if agent_name == "td3" else None)
    for r in range(args.rounds):
        order = list(runners) if r % 2 == 0 else list(reversed(runners))
        for i, v in enumerate(order):
            if i == len(order) // 2:
                rates.append(fast.matmul_rate(shapes, seconds=0.05 if args.quick else 0.2, repeats=1))
            ups[v].append(n / runners[v](n))
        print(f"  {size} round {r + 1}/{args.rounds}: " + ", ".join(f"{v} {ups[v][-1]:.0f}" for v in runners)
              + f", matmul {rates[-1]:.1f} GFLOP/s", flush=True)
    med = {v: statistics.median(x) for v, x in ups.items()}
    # paired: each round's ratio to today's of the same round (the load drifts between rounds)
    paired = ({v: statistics.median(a / t for a, t in zip(x, ups["today"], strict=True)) for v, x in ups.items()}
              if "today" in ups else {})
    flops = agent_flops(agent_name, hidden, batch)
    rate = statistics.median(rates)
    limit_s = flops / (rate * 1e9)
    # of the limit, paired: each round's updates/s against that round's FLOP limit
    of_limit = {v: statistics.median(u * flops / (g * 1e9) for u, g in zip(x, rates, strict=True))
                for v, x in ups.items()}
    out: dict[str, Any] = {"size": size, "hidden": hidden, "batch": batch, "updates_per_round": n, "ups": ups,
                           "median_ups": med, "paired_ratio_to_today": paired, "update_mflop": flops / 1e6, "matmul_gflops": rate,
                           "limit_ups": 1.0 / limit_s, "matmul_gflops_per_round": rates,
                           "of_limit_paired": of_limit, "compile_s": compile_s}
    out["break_even_updates"] = {}
    for v in compile_s:  # against the same path eager
        ref = "today" if v == "today-compiled" else "fast-eager"
        if ref in med:
            out["break_even_updates"][v] = (compile_s[v] / (1.0 / med[ref] - 1.0 / med[v]) if med[v] > med[ref]
                                            else None)
    agree = [v for v in ("fast-compiled", "fast-compiled-target") if v in standalone]
    if agree:
        out["max_abs_diff_compiled_vs_eager"] = loss_agreement(data, hidden, batch, standalone[agree[0]])
    if args.profile:
        out["profile"] = {v: profile_top(runners[v], max(20, n)) for v in runners if v not in ("sb3", "baseline")}
    return out


def write_report(result: dict[str, Any], path: Path) -> str:
    m = result["machine"]
    env_s = result["env_step_s"]
    lines = [
        f"# Update speed: {AGENTS[result['agent']][1][:-5]} updates per second against today's agent, SB3 and the FLOP "
        "limit", "",
        "Generated by `benchmarks/bench_update.py` (do not edit by hand).", "",
        f"Command: `{result['command']}`", "",
        f"Machine: {m['cpu']}, {m['cpu_count']} CPUs, shared with other jobs: load average "
        f"{', '.join(f'{x:.2f}' for x in result['load_before'])} before, "
        f"{', '.join(f'{x:.2f}' for x in result['load_after'])} after; torch {m['torch']}, "
        f"stable-baselines3 {m['stable_baselines3']}, 1 torch thread, {m['date']}.", "",
        "All variants of a size run in one process, interleaved (the order alternates every round); medians "
        "over rounds. Absolute numbers move with the load; compare within a size. `x today`: the median's ratio "
        f"to `today` (this tree's `{AGENTS[result['agent']][1]}.update`); `paired`: the median over rounds of each round's ratio to "
        "that round's `today` (robust to the load drifting between rounds). `of limit`: the FLOP limit's time per update / the measured "
        "one (limit = the update's matmul FLOPs / the matmul rate measured here on its shapes, in every round: the "
        "median over rounds of each round's fraction). `run steps/s`: "
        f"1 / (env step + update) with the measured HalfCheetah-v5 step of {1e3 * env_s:.3f} ms, one update per "
        "step (the FLOP-plus-environment bound in the last line of each size).", "",
    ]
    for s in result["sizes"]:
        med, base = s["median_ups"], s["median_ups"].get("today")
        lines += [f"## {s['size']} (update {s['update_mflop']:.1f} MFLOP, matmul rate {s['matmul_gflops']:.1f} GFLOP/s median, "
                  f"{s['updates_per_round']} updates x {len(next(iter(s['ups'].values())))} rounds)", "",
                  "| variant | updates/s | x today | x today, paired | of limit | run steps/s | rounds |",
                  "|---|---:|---:|---:|---:|---:|---|"]
        for v, u in med.items():
            ratio = f"{u / base:.2f}" if base else ""
            pr = s["paired_ratio_to_today"].get(v)
            lines.append(f"| {v} | {u:.1f} | {ratio} | {'' if pr is None else f'{pr:.2f}'} | {s['of_limit_paired'][v]:.1%} | "
                         f"{1.0 / (env_s + 1.0 / u):.0f} | "
                         + ", ".join(f"{x:.0f}" for x in s["ups"][v]) + " |")
        lines.append(f"| FLOP limit | {s['limit_ups']:.0f} | | 100% | {1.0 / (env_s + 1.0 / s['limit_ups']):.0f} | |")
        if s.get("compile_s"):
            be = s.get("break_even_updates", {})
            lines += ["", "Compile (first calls, " + ("warm" if result["warm_cache"] else "empty") + " inductor cache): "
                      + "; ".join(f"{v} {c:.1f} s, break-even "
                                  + (f"{be[v]:,.0f} updates" if be.get(v) else "never (not faster than its eager path)")
                                  for v, c in s["compile_s"].items())
                      + ". A variant compiled after another that compiled the same functions reuses its graphs "
                      "(Dynamo caches by code object; new modules' parameters are inputs, not constants), so only "
                      "the first one's seconds are a compile from nothing."]
        if "max_abs_diff_compiled_vs_eager" in s:
            lines.append(f"Compiled vs eager losses on one batch: max |diff| {s['max_abs_diff_compiled_vs_eager']:.2e}.")
        if "profile" in s:
            lines += ["", "Profile (torch.profiler, self CPU ms per update, top operators):", ""]
            for v, rows in s["profile"].items():
                lines.append(f"- **{v}**: " + "; ".join(
                    f"`{r['op'][:48]}` {r['self_ms']:.2f} ms ({r['share']:.0%}, {r['calls']:.0f} calls)" for r in rows))
        lines.append("")
    text = "\n".join(lines)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".md").write_text(text)
    path.with_suffix(".json").write_text(json.dumps(result, indent=2, default=str))
    return text


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--agent", default="sac", choices=list(AGENTS), help="whose update: SAC (all variants), TD3, "
                                                                         "REDQ or BAC (today, today-autograd, "
                                                                         "today-compiled; sb3: TD3 only)")
    p.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES), help="network/batch sizes")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--rounds", type=int, default=15, help="interleaved rounds per size")
    p.add_argument("--updates", type=int, default=0, help="updates per round and variant (0: 3000 / hidden)")
    p.add_argument("--warmup", type=int, default=20, help="untimed updates per variant first (compiles)")
    p.add_argument("--prefill", type=int, default=10_000, help="transitions in the replay buffers")
    p.add_argument("--mode", default=None, choices=[m for m in fast.COMPILE_MODES if m], help="torch.compile mode")
    p.add_argument("--warm-cache", action="store_true", help="keep the user's inductor cache (compile seconds then "
                                                             "are those of a rerun)")
    p.add_argument("--profile", action="store_true", help="torch.profiler's top operators per variant")
    p.add_argument("--baseline-tree", type=Path, default=None, help="another checkout whose SACAgent.update runs as "
                                                                    "the 'baseline' variant, in lockstep")
    p.add_argument("--quick", action="store_true", help="a tiny size, 2 rounds, to a temp folder")
    p.add_argument("--out", type=Path, default=None, help="results path without suffix (default: "
                                                          "benchmarks/results/update_speed, _td3, _redq)")
    args = p.parse_args(argv)
    if args.agent != "sac":
        bad = [v for v in args.variants if v not in ANY_AGENT or (v == "sb3" and args.agent == "redq")]
        if bad and args.variants != list(VARIANTS):
            p.error(f"--agent {args.agent} has no variant(s) {', '.join(bad)}")
        args.variants = [v for v in args.variants if v not in bad]
    if args.out is None:
        suffix = "" if args.agent == "sac" else f"_{args.agent}"
        args.out = ROOT / "benchmarks" / "results" / f"update_speed{suffix}"
    return args


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    command = "python benchmarks/bench_update.py " + " ".join(argv if argv is not None else sys.argv[1:])
    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_update_"))
    if not args.warm_cache:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(tmp / "inductor")
    sizes = {"16x2/32": (16, 32)} if args.quick else {s: SIZES[s] for s in args.sizes}
    if args.quick:
        args.rounds, args.updates, args.warmup, args.prefill = 2, 5, 3, 500
        args.out = tmp / "update_speed"
    load_before = os.getloadavg()
    result: dict[str, Any] = {"command": command.strip(), "agent": args.agent, "machine": machine_info(),
                              "load_before": load_before,
                              "warm_cache": args.warm_cache, "mode": args.mode}
    print(f"collecting {args.prefill:,} {ENV} transitions", flush=True)
    data = collect_transitions(args.prefill)
    result["env_step_s"] = env_step_seconds(200 if args.quick else 2000)
    result["sizes"] = [bench_size(name, h, b, data, args, tmp) for name, (h, b) in sizes.items()]
    result["load_after"] = os.getloadavg()
    text = write_report(result, args.out)
    print("\n" + text)
    print(f"wrote {args.out.with_suffix('.md')}")
    return result


if __name__ == "__main__":
    main()
