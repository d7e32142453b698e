"""SAC with ACE in TorchRL's own style: GymEnv, Collector (SyncDataCollector), ReplayBuffer, SACLoss, SoftUpdate.

The loop follows TorchRL's SAC (``sota-implementations/sac/sac.py``): a collector yields
batches of frames, the replay buffer (``LazyTensorStorage``) takes them, and every batch
gives a few updates of a loss module that owns the networks and their targets. ACE
(Ji et al., ICML 2024, Algorithm 1) adds three things, marked ``# ACE:``:

1. :func:`integrations.torchrl_ace.observe_tensordict` feeds each collector batch to D_c
   and refits the causal weights ``w`` of the action dimensions on the reward (Eq. 1);
2. :class:`integrations.torchrl_ace.CausalSACLoss` is TorchRL's ``SACLoss`` with
   ``sum_i w_i log pi(a_i|s)`` in the actor loss, the soft target and the temperature
   loss (Eq. 2-3), reading ``w`` from the :class:`ace_plug.ACE` at every call;
3. ``ace.after_actor_backward()``, after the actor's ``backward()`` and ``step()``, soft
   resets the loss's actor, critics and target critics by the actor's gradient dormancy
   (Eq. 4; :func:`integrations.torchrl_ace.make_ace`).

Run:  python examples/torchrl_sac_ace.py --total-frames 100000 --reset-interval 20000
(``--help`` lists every flag). Scale ``--reset-interval``/``--reset-start`` and
``--causal-interval`` to the run: the paper's 200,000-update interval never fires in a
shorter one. A run too short for an update (``--total-frames`` up to
``--init-random-frames``), a causal fit or a soft reset says so on stderr before it starts
(``note: ...``) and again at its end.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script from a checkout
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import DoubleToFloat, GymEnv, StepCounter, TransformedEnv
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SoftUpdate

try:  # torchrl 0.14 names its single-process collector Collector; older releases SyncDataCollector
    from torchrl.collectors import Collector
except ImportError:  # pragma: no cover - older torchrl
    from torchrl.collectors import SyncDataCollector as Collector

from integrations.common.config import flag, parse_config, validate
from integrations.torchrl_ace import CausalSACLoss, make_ace, observe_tensordict


@dataclass
class Args:
    """Settings of the example (``--kebab-case`` flags)."""

    env: str = flag("HalfCheetah-v5", "gymnasium id of a Box-action environment")
    seed: int = flag(1, "seed of torch, the environment and the resets", unbounded="any int seed")
    total_frames: int = flag(100_000, "environment frames in all", low=1)
    frames_per_batch: int = flag(1_000, "frames the collector yields per batch", low=1)
    init_random_frames: int = flag(5_000, "frames of random actions before the first update", low=0)
    updates_per_batch: int = flag(1_000, "gradient updates after each batch (TorchRL: utd * frames)", low=0)
    buffer_size: int = flag(1_000_000, "replay buffer capacity", low=1)
    batch_size: int = flag(256, "minibatch size", low=1)
    hidden: int = flag(256, "units of the two hidden layers of actor and critics", low=1)
    lr: float = flag(3e-4, "Adam learning rate of actor, critics and temperature", low=0.0, low_exclusive=True)
    gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    tau: float = flag(0.005, "Polyak coefficient of the target critics (SoftUpdate)", low=0.0, high=1.0)
    causal_sample_size: int = flag(10_000, "N_c: transitions in D_c", low=1)
    causal_interval: int = flag(10_000, "I: frames between causal refits", low=1)
    causal_method: str = flag("reward-row", "estimator of the action effects (ace_plug.estimate_action_effects)")
    reset_interval: int = flag(200_000, "actor updates between soft resets (paper: 200,000)", low=1)
    reset_start: int = flag(5_000, "no reset before this many actor updates", low=0)
    threads: int = flag(1, "torch CPU threads (0: torch's default)", low=0)
    log_every: int = flag(10, "print a line every this many batches (0: never)", low=0)

    def __post_init__(self) -> None:
        validate(self)


def make_env(args: Args) -> TransformedEnv:
    """The environment as TorchRL wraps gymnasium: float32 observations and a step counter."""
    env = GymEnv(args.env, device="cpu")
    env = TransformedEnv(env, DoubleToFloat())
    env.append_transform(StepCounter())
    env.set_seed(args.seed)
    return env


def make_networks(env: TransformedEnv, hidden: int) -> tuple[ProbabilisticActor, ValueOperator]:
    """TorchRL's SAC networks: a TanhNormal actor and a Q-value operator on (observation, action)."""
    action_spec = env.action_spec
    obs_dim = env.observation_spec["observation"].shape[-1]
    action_dim = action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=[hidden, hidden], activation_class=nn.ReLU),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4),
    )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        default_interaction_type=InteractionType.RANDOM,
    )
    qvalue = ValueOperator(
        MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=[hidden, hidden], activation_class=nn.ReLU),
        in_keys=["observation", "action"],
    )
    return actor, qvalue


def planned_updates(args: Args) -> tuple[int, int]:
    """``(frames, updates)`` the run will make: the collector rounds ``total_frames`` up to
    whole batches, and each batch that ends at or after ``init_random_frames`` gives
    ``updates_per_batch`` updates (one actor update each)."""
    batches = -(-args.total_frames // args.frames_per_batch)
    first = max(1, -(-args.init_random_frames // args.frames_per_batch))  # the first batch that updates
    return batches * args.frames_per_batch, max(0, batches - first + 1) * args.updates_per_batch


def schedule_notes(args: Args, ace: Any) -> list[str]:
    """What the run cannot do in its frames, said before it starts (empty when all can happen)."""
    frames, updates = planned_updates(args)
    notes: list[str] = []
    if updates == 0:
        why = ("--updates-per-batch is 0" if args.updates_per_batch == 0 else
               f"updates start once {args.init_random_frames} frames are collected (--init-random-frames) "
               f"and the run collects {frames} (--total-frames)")
        notes.append(f"no gradient update can happen: {why}; the policy stays its initial one")
    tracker = ace.causal_tracker
    if tracker is not None and tracker.warmup > frames:
        notes.append(f"no causal fit can happen: the first needs {tracker.warmup} transitions in D_c "
                     f"(--causal-sample-size) and the run collects {frames}; the weights stay 1")
    reset = ace.ace_reset
    if reset is not None and updates > 0 and reset.first_due() > updates:
        notes.append(f"no soft reset can happen: the first is due at actor update {reset.first_due()} "
                     f"(--reset-interval {reset.interval}, --reset-start {reset.start}) and the run makes {updates}")
    return notes


def end_notes(args: Args, ace: Any, frames: int, updates: int) -> list[str]:
    """The end-of-run lines on what did not happen: no gradient update, no soft reset."""
    notes: list[str] = []
    if updates == 0:
        notes.append(f"no gradient update was made in {frames} frames (--init-random-frames "
                     f"{args.init_random_frames}, --updates-per-batch {args.updates_per_batch}); "
                     "the policy is its initial one")
    elif ace.ace_reset is not None and not ace.history["resets"]:
        notes.append(f"no soft reset happened: the first is due at actor update {ace.ace_reset.first_due()}, "
                     f"the run made {updates}")
    return notes


def train(args: Args) -> dict[str, Any]:
    """Run the loop; returns what a test checks (frames, updates, fits, weights, resets, losses)."""
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    env = make_env(args)
    actor, qvalue = make_networks(env, args.hidden)
    with torch.no_grad():  # initialise lazy shapes with one rollout step, as TorchRL's examples do
        actor(env.reset())

    # ACE: TorchRL's SACLoss with the causality-aware log-prob (Eq. 2-3)
    loss = CausalSACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", delay_actor=False,
                         delay_qvalue=True, alpha_init=1.0, action_spec=env.action_spec)
    loss.make_value_estimator(gamma=args.gamma)
    target_updater = SoftUpdate(loss, eps=1.0 - args.tau)
    actor_opt = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=args.lr)
    critic_opt = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=args.lr)
    alpha_opt = torch.optim.Adam([loss.log_alpha], lr=args.lr)

    # ACE: causal weights on D_c and the dormancy-guided soft reset of the loss's networks (Eq. 4)
    ace = make_ace(loss, actor_opt, critic_opt, causal_sample_size=args.causal_sample_size,
                   causal_interval=args.causal_interval, causal_method=args.causal_method,
                   reset_interval=args.reset_interval, reset_start=args.reset_start, generator=args.seed)
    loss.causal_weights = ace  # ACE: the loss reads ace.weights at every call

    for note in schedule_notes(args, ace):
        print(f"note: {note}", file=sys.stderr, flush=True)

    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.total_frames,
                          init_random_frames=args.init_random_frames, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(args.buffer_size), batch_size=args.batch_size)
    history: dict[str, list[float]] = {"loss_qvalue": [], "loss_actor": [], "loss_alpha": [], "alpha": [], "entropy": []}
    frames = updates = 0
    start = time.time()
    try:
        for i, data in enumerate(collector):
            frames += data.numel()
            observe_tensordict(ace, data)  # ACE: D_c gets (s_t, a_t, r_t) of every frame; refit when due
            buffer.extend(data.reshape(-1))
            if frames < args.init_random_frames:
                continue
            for _ in range(args.updates_per_batch):
                sample = buffer.sample()
                out = loss(sample)
                for opt in (critic_opt, actor_opt, alpha_opt):
                    opt.zero_grad()
                # one backward, as TorchRL's SAC: the actor loss reads the critics' (detached) weights
                (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
                for opt in (critic_opt, actor_opt, alpha_opt):
                    opt.step()
                ace.after_actor_backward()  # ACE: after the actor's backward() and step(), before zero_grad()
                target_updater.step()
                updates += 1
                for key in history:
                    history[key].append(float(out[key].detach()))
            collector.update_policy_weights_()
            if args.log_every and i % args.log_every == 0 and history["loss_qvalue"]:
                p = ace.progress()
                print(f"frames {frames} updates {updates} q {history['loss_qvalue'][-1]:.3f} "
                      f"entropy {history['entropy'][-1]:.2f} w {[round(float(x), 2) for x in p['weights']]} "
                      f"resets {p['reset/count']} ({time.time() - start:.0f} s)", flush=True)
    finally:
        collector.shutdown()
        ace.close()
    progress = ace.progress()
    assert ace.causal_tracker is not None
    notes = end_notes(args, ace, frames, updates)
    for note in notes:
        print(note, flush=True)
    return {"frames": frames, "observed": ace.causal_tracker.steps, "updates": updates, "fits": progress["causal/fits"], "weights": progress["weights"],
            "resets": list(ace.history["resets"]), "losses": history, "summary": ace.causal_summary(), "notes": notes}


def main(argv: list[str] | None = None) -> None:
    args = parse_config(Args, argv, description=__doc__.splitlines()[0])
    out = train(args)
    finite = all(math.isfinite(x) for v in out["losses"].values() for x in v)
    print(f"done: {out['frames']} frames, {out['updates']} updates, weights {[round(float(x), 3) for x in out['weights']]}, "
          f"{len(out['resets'])} resets, {out['summary']}, losses finite: {finite}")


if __name__ == "__main__":
    main()
