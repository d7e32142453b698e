"""``--precision {fp32,bf16,fp64}`` (issue 19; ``auto``: tests/test_precision_auto.py): fp32 unchanged, bf16 keeps what must be float32 in float32."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from ace_plug.dormancy import gradient_dormancy
from integrations.bac_ace import BACAgent, BACConfig
from integrations.common import precision as prec
from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import load_checkpoint
from integrations.common.config import parse_config
from integrations.common.datasets import OfflineDataset
from integrations.common.nstep import NStepReplayBuffer
from integrations.common.precision import PRECISIONS, autocast_dtype, autocast_for, check_precision, cpu_bf16_support
from integrations.cql_ace import CQLAgent, CQLConfig, dataset_buffer
from integrations.drm_ace import DrMAgent, DrMConfig
from integrations.redq_ace import REDQAgent, REDQConfig
from integrations.sac_ace import SACAgent, SACConfig, train
from integrations.td3_ace import TD3Agent, TD3Config

CPU = torch.device("cpu")
SPACE = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32))
SMALL = dict(hidden=16, batch_size=16, env="Pendulum-v1", device="cpu", progress=False)


@pytest.fixture(autouse=True)
def _quiet_cpu_warning():
    """This test machine may lack AMX: the bf16 speed warning is tested on its own below."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="--precision bf16", category=RuntimeWarning)
        yield


def _tiny(tmp_path: Path, **kw: Any) -> SACConfig:
    base = dict(SMALL, total_steps=300, learning_starts=100, buffer_size=1_000, causal_sample_size=100,
                causal_interval=100, reset_interval=50, reset_start=20, eval_every=300, eval_episodes=1,
                checkpoint_every=150, log_every=50, out=str(tmp_path / "run"), threads=1, causal_method="reward-ols")
    return SACConfig(**(base | kw))


def _filled(obs_dim: int = 3, action_dim: int = 2, n: int = 64) -> ReplayBuffer:
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(obs_dim, action_dim, 200, seed=0)
    for _ in range(n):
        buf.add(rng.normal(size=obs_dim), rng.uniform(-1, 1, action_dim), float(rng.normal()),
                rng.normal(size=obs_dim), False, False)
    return buf


def _float_tensors(tree: Any, prefix: str = "") -> list[tuple[str, torch.Tensor]]:
    if isinstance(tree, torch.Tensor):
        return [(prefix, tree)] if tree.is_floating_point() else []
    if isinstance(tree, dict):
        return [t for k, v in tree.items() for t in _float_tensors(v, f"{prefix}.{k}")]
    if isinstance(tree, (list, tuple)):
        return [t for i, v in enumerate(tree) for t in _float_tensors(v, f"{prefix}.{i}")]
    return []


# ---------------------------------------------------------------------------- the helper
def test_autocast_for_fp32_is_a_no_op_and_bf16_autocasts_matmuls():
    assert PRECISIONS == ("fp32", "bf16", "fp64")
    assert isinstance(autocast_for("fp32", CPU), contextlib.nullcontext)
    assert isinstance(autocast_for("fp64", CPU), contextlib.nullcontext)
    assert autocast_dtype("fp32") is None and autocast_dtype("bf16") is torch.bfloat16 and autocast_dtype("fp64") is None
    lin = nn.Linear(4, 3)
    x = torch.randn(5, 4)
    with autocast_for("bf16", "cpu"):
        y = lin(x)
        z = torch.exp(y.float())  # elementwise on float32 stays float32 inside the region
    assert y.dtype == torch.bfloat16 and z.dtype == torch.float32
    # the bf16 product is the float32 one rounded: close, but not equal
    torch.testing.assert_close(y.float(), lin(x), rtol=2e-2, atol=2e-2)
    with pytest.raises(ValueError, match="precision must be one of fp32, bf16, fp64, got 'fp16'"):
        autocast_for("fp16", CPU)


def test_precision_is_a_config_flag_with_choices():
    assert SACConfig().precision == "fp32"
    assert parse_config(SACConfig, ["--precision", "bf16"]).precision == "bf16"
    for cls in (SACConfig, REDQConfig, BACConfig, CQLConfig, DrMConfig):
        assert cls().precision == "fp32", cls
    with pytest.raises(ValueError, match="precision must be one of 'fp32', 'bf16', 'fp64', 'auto', got 'fp16'"):
        SACConfig(precision="fp16")
    with pytest.raises(SystemExit):
        parse_config(SACConfig, ["--precision", "fp16"])


def test_cpu_support_matches_proc_cpuinfo():
    support = cpu_bf16_support()
    assert set(support) == {"capability", "amx_bf16", "avx512_bf16"}
    assert support["capability"] == torch.backends.cpu.get_cpu_capability()
    flags = prec._cpu_flags()
    if flags:  # Linux: torch's probe and the kernel's flags agree
        assert support["amx_bf16"] == ("amx_bf16" in flags)
        assert support["avx512_bf16"] == ("avx512_bf16" in flags)


def test_bf16_warns_once_where_it_is_slow(monkeypatch):
    monkeypatch.setattr(prec, "_WARNED", set())
    monkeypatch.setattr(prec, "bf16_is_fast", lambda device: False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_precision("fp32", CPU)  # never warns
        SACAgent(3, SPACE, SACConfig(**SMALL, precision="bf16"), CPU)
        SACAgent(3, SPACE, SACConfig(**SMALL, precision="bf16"), CPU)  # once per process and device type
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == 1 and "neither AMX" in msgs[0] and "--precision fp32" in msgs[0]
    monkeypatch.setattr(prec, "_WARNED", set())
    monkeypatch.setattr(prec, "bf16_is_fast", lambda device: True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_precision("bf16", CPU)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]


# ------------------------------------------------------------------------ fp32 unchanged
def _agent_tensors(summary: dict[str, Any]) -> dict[str, torch.Tensor]:
    return dict(_float_tensors(summary["agent"].state_dict()))


@pytest.mark.slow
def test_explicit_fp32_equals_the_default_bit_for_bit(tmp_path):
    default = train(_tiny(tmp_path / "a", algo="ace"))
    flagged = parse_config(SACConfig, [
        f"--{k.replace('_', '-')}={v}" for k, v in dataclasses.asdict(_tiny(tmp_path / "b", algo="ace")).items()
        if k in ("env", "total_steps", "learning_starts", "hidden", "batch_size", "buffer_size", "causal_sample_size",
                 "causal_interval", "reset_interval", "reset_start", "eval_every", "eval_episodes",
                 "checkpoint_every", "log_every", "out", "threads", "causal_method", "device", "algo")
    ] + ["--no-progress", "--precision", "fp32"])
    assert flagged.precision == "fp32" and "precision" in flagged._explicit_fields
    explicit = train(flagged)
    a, b = _agent_tensors(default), _agent_tensors(explicit)
    assert sorted(a) == sorted(b)
    assert all(torch.equal(a[k], b[k]) for k in a), [k for k in a if not torch.equal(a[k], b[k])][:3]
    assert default["last_eval"] == explicit["last_eval"]


# --------------------------------------------------------------------- bf16: what is float32
def test_bf16_sac_steps_keep_targets_losses_log_probs_and_state_float32():
    torch.manual_seed(0)
    agent = SACAgent(3, SPACE, SACConfig(**SMALL, precision="bf16", algo="sac"), CPU)
    batch = _filled().sample(16, CPU)
    target = agent.critic_target_value(batch)
    assert target.dtype == torch.float32
    critic_metrics = agent.critic_step(batch, target)
    assert critic_metrics["critic_loss"].dtype == torch.float32 and critic_metrics["q_mean"].dtype == torch.float32
    for name, p in agent.critic.named_parameters():
        assert p.grad is not None and p.grad.dtype == torch.float32 and p.grad.abs().sum() > 0, name
    log_prob, actor_metrics = agent.actor_step(batch)
    assert log_prob.dtype == torch.float32 and actor_metrics["actor_loss"].dtype == torch.float32
    for name, p in agent.actor.named_parameters():
        assert p.grad is not None and p.grad.dtype == torch.float32 and p.grad.abs().sum() > 0, name
    alpha_metrics = agent.temperature_step(log_prob)
    assert alpha_metrics["alpha_loss"].dtype == torch.float32 and agent.log_alpha.grad.dtype == torch.float32
    with agent.amp():
        sample = agent.actor.sample(batch.obs)
    assert sample.log_prob.dtype == torch.float32 and sample.action.dtype == torch.float32
    for opt in (agent.actor_opt, agent.critic_opt, agent.alpha_opt):
        for state in opt.state.values():
            for key, value in state.items():
                if key != "step":
                    assert value.dtype == torch.float32, key
    for net in (agent.actor, agent.critic, agent.critic_target):
        assert all(p.dtype == torch.float32 for p in net.parameters())


def test_bf16_forward_is_bf16_rounded_fp32_forward():
    """The critic's bf16 forward is the float32 one up to bfloat16 rounding (so autocast did run)."""
    torch.manual_seed(0)
    agent = SACAgent(3, SPACE, SACConfig(**SMALL, precision="bf16", algo="sac"), CPU)
    obs, act = torch.randn(32, 3), torch.rand(32, 2) - 0.5
    q32 = agent.critic(obs, act)
    with agent.amp():
        q16 = agent.critic(obs, act)
    assert q16.dtype == torch.float32
    assert not torch.equal(q16, q32)
    torch.testing.assert_close(q16, q32, rtol=5e-2, atol=2e-2)


def _redq(precision: str = "bf16") -> tuple[Any, Any]:
    cfg = REDQConfig(**SMALL, precision=precision, utd_ratio=2, critics=4, algo="ace-redq")
    return REDQAgent(3, SPACE, cfg, CPU), _filled()


def _bac(precision: str = "bf16") -> tuple[Any, Any]:
    return BACAgent(3, SPACE, BACConfig(**SMALL, precision=precision, algo="ace-bac"), CPU), _filled()


def _cql(precision: str = "bf16", lagrange: bool = False) -> tuple[Any, Any]:
    rng = np.random.default_rng(0)
    n = 100
    data = OfflineDataset(rng.normal(size=(n, 3)), rng.uniform(-1, 1, (n, 2)), rng.normal(size=n),
                          rng.normal(size=(n, 3)), np.zeros(n), np.zeros(n), name="toy")
    cfg = CQLConfig(hidden=16, batch_size=16, device="cpu", progress=False, precision=precision, algo="cql-ace",
                    causal_sample_size=50, cql_lagrange=lagrange)
    agent = CQLAgent(data, SPACE, cfg, CPU)
    return agent, dataset_buffer(data, np.zeros(3), np.ones(3), seed=0)


def _drm(precision: str = "bf16") -> tuple[Any, Any]:
    cfg = DrMConfig(env="dmc/walker-walk", obs="state", hidden=16, feature_dim=8, batch_size=16, device="cpu",
                    progress=False, precision=precision, algo="ace-drm", update_every=1, nstep=2)
    space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    agent = DrMAgent((3,), space, cfg, CPU)
    buf = NStepReplayBuffer(3, 2, 200, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(64):
        buf.add(rng.normal(size=3), rng.uniform(-1, 1, 2), float(rng.normal()), rng.normal(size=3), False, False)
    agent.steps = 64
    return agent, buf


def _td3(precision: str = "bf16") -> tuple[Any, Any]:
    return TD3Agent(3, SPACE, TD3Config(**SMALL, precision=precision, algo="ace-td3"), CPU), _filled()


AGENTS: dict[str, Callable[..., tuple[Any, Any]]] = {
    "td3": _td3, "redq": _redq, "bac": _bac, "cql": _cql, "cql-lagrange": lambda precision="bf16": _cql(precision, True),
    "drm": _drm,
}


@pytest.mark.parametrize("name", list(AGENTS))
def test_bf16_update_of_every_agent_keeps_float32(name):
    torch.manual_seed(0)
    agent, buffer = AGENTS[name]()
    for _ in range(getattr(agent.cfg, "policy_delay", 1)):  # TD3: the actor steps on every 2nd update
        metrics = agent.update(buffer)
    assert metrics
    for key, value in metrics.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            assert value.dtype == torch.float32, key
            assert torch.isfinite(value).all(), key
    for path, tensor in _float_tensors(agent.state_dict()):
        assert tensor.dtype == torch.float32, path
    nets = {"actor": agent.actor, "critic": agent.critic}
    if hasattr(agent, "value"):
        nets["value"] = agent.value
    for net_name, net in nets.items():
        for pname, p in net.named_parameters():
            assert p.grad is not None, f"{net_name}.{pname} got no gradient"
            assert p.grad.dtype == torch.float32, f"{net_name}.{pname}"


# ----------------------------------------------------------------- dormancy and the reset
def _dormancy_by_hand(module: nn.Module, tau: float) -> float:
    """Definition 3.1-3.2 in float64 from the gradients: row norms of each layer's weight
    gradient over their layer mean, dormant where <= tau, over all neurons."""
    dormant = total = 0
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            norms = layer.weight.grad.double().norm(dim=1)
            ratio = norms / norms.mean()
            dormant += int((ratio <= tau).sum())
            total += norms.numel()
    return dormant / total


def test_bf16_dormancy_and_reset_read_float32_gradients():
    torch.manual_seed(0)
    tau = 0.6  # high enough that some neurons count, so the comparison means something
    cfg = SACConfig(**SMALL, precision="bf16", algo="sac-reset", dormancy_tau=tau, reset_interval=1, reset_start=0,
                    log_every=1)
    agent = SACAgent(3, SPACE, cfg, CPU)
    batch = _filled().sample(16, CPU)
    agent.critic_step(batch, agent.critic_target_value(batch))
    with agent.amp():  # the actor step's loss, as actor_step computes it
        pi = agent.actor.sample(batch.obs)
        q = agent.policy_q(batch.obs, pi.action)
    (agent.alpha.detach() * agent.ace.log_prob(pi.log_prob) - q).mean().backward()
    grads = [p.grad for p in agent.actor.parameters()]
    assert all(g.dtype == torch.float32 for g in grads)
    want = _dormancy_by_hand(agent.actor, tau)
    assert 0.0 < want < 1.0
    assert gradient_dormancy(agent.actor, tau) == pytest.approx(want, abs=1e-12)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    event = agent.ace.after_actor_backward()  # the soft reset, due at every update here
    assert event is not None and event.reset
    assert event.dormancy == pytest.approx(want, abs=1e-12)
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.actor.parameters(), strict=True))
    assert all(p.dtype == torch.float32 for p in agent.actor.parameters())
    assert all(p.dtype == torch.float32 for p in agent.critic_target.parameters())


# --------------------------------------------------------------- run, checkpoint, resume
@pytest.mark.slow
def test_bf16_run_trains_checkpoints_and_resumes(tmp_path):
    cfg = _tiny(tmp_path, algo="ace", precision="bf16", total_steps=200, checkpoint_every=200, eval_every=200)
    first = train(cfg)
    out = Path(first["out"])
    assert json.loads((out / "config.json").read_text())["precision"] == "bf16"
    state = load_checkpoint(out / "checkpoint.pt")
    assert state["config"]["precision"] == "bf16" and state["step"] == 200
    assert state["agent"]["critic_updates"] == 100
    assert all(t.dtype == torch.float32 for _, t in _float_tensors(state["agent"]))
    assert all(math.isfinite(float(t.sum())) for _, t in _float_tensors(state["agent"]))
    w0 = state["agent"]["actor"]["trunk.0.weight"].clone()

    with pytest.raises(ValueError, match=r"precision: 'bf16' in the checkpoint, 'fp32' now"):
        train(dataclasses.replace(cfg, resume=True, total_steps=260, precision="fp32"))
    resumed = train(dataclasses.replace(cfg, resume=True, total_steps=260))
    assert resumed["step"] == 260
    again = load_checkpoint(out / "checkpoint.pt")
    assert again["agent"]["critic_updates"] == 160 and again["config"]["precision"] == "bf16"
    assert not torch.equal(again["agent"]["actor"]["trunk.0.weight"], w0)  # it trained on

    overridden = train(dataclasses.replace(cfg, resume=True, total_steps=280, precision="fp32", resume_override=True))
    assert overridden["step"] == 280
    assert load_checkpoint(out / "checkpoint.pt")["config"]["precision"] == "fp32"


@pytest.mark.parametrize("name", list(AGENTS))
def test_bf16_update_of_every_agent_runs_under_autocast(name):
    """Same seed, same batch: the bf16 update moves the weights as the fp32 one does up to
    bfloat16 rounding, and not identically (the update's forward passes did autocast)."""
    after = {}
    for precision in PRECISIONS:
        torch.manual_seed(0)
        agent, buffer = AGENTS[name](precision)
        agent.update(buffer)
        after[precision] = torch.cat([p.detach().flatten() for p in [*agent.actor.parameters(),
                                                                     *agent.critic.parameters()]])
    assert not torch.equal(after["fp32"], after["bf16"])
    torch.testing.assert_close(after["bf16"], after["fp32"], rtol=0.0, atol=5e-3)


def test_bench_precision_quick_writes_consistent_records(tmp_path, monkeypatch):
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_precision.py"
    spec = importlib.util.spec_from_file_location("bench_precision", path)
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "bench_precision", bench)  # its dataclass looks itself up there
    spec.loader.exec_module(bench)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # keep this process's threads
    with pytest.raises(ValueError, match="HIDDENxLAYERS/BATCH"):
        bench.Size.parse("512/2")
    record = bench.main(["--quick", "--agents", "sac", "--out", str(tmp_path / "p")])
    saved = json.loads((tmp_path / "p.json").read_text())
    assert saved["results"] == json.loads(json.dumps(record["results"]))
    (row,) = saved["results"]
    assert (row["agent"], row["size"], row["threads"]) == ("sac", "32x2/32", 1)
    assert row["speedup"] == pytest.approx(row["bf16"] / row["fp32"])
    assert row["fp32"] == pytest.approx(np.median(row["rounds"]["fp32"]))
    assert saved["machine"]["amx_bf16"] == cpu_bf16_support()["amx_bf16"] and len(saved["load_before"]) == 3
    assert "| sac | 32x2/32 | 1 |" in (tmp_path / "p.md").read_text()


# -- --precision fp64 (issue 27: numbers that hardly depend on the CPU's kernels) ---------------

def test_default_dtype_is_set_for_the_block_and_restored_also_on_an_error():
    assert prec.master_dtype("fp32") is torch.float32 and prec.master_dtype("bf16") is torch.float32
    with prec.default_dtype("fp64") as dtype:
        assert dtype is torch.float64 and torch.get_default_dtype() is torch.float64
        assert nn.Linear(2, 1).weight.dtype is torch.float64 and torch.tensor(1.5).dtype is torch.float64
    assert torch.get_default_dtype() is torch.float32
    with pytest.raises(RuntimeError, match="boom"), prec.default_dtype("fp64"):
        raise RuntimeError("boom")
    assert torch.get_default_dtype() is torch.float32
    with pytest.raises(ValueError, match="precision must be one of"):
        prec.master_dtype("fp16")


def test_full_precision_upcasts_only_reduced_dtypes():
    x32, x64 = torch.ones(3), torch.ones(3, dtype=torch.float64)
    assert prec.full_precision(x32) is x32 and prec.full_precision(x64) is x64  # the same tensors: no copy
    assert prec.full_precision(torch.ones(3, dtype=torch.bfloat16)).dtype is torch.float32
    assert prec.full_precision(torch.ones(3, dtype=torch.float16)).dtype is torch.float32


def test_fp64_is_refused_on_mps():
    with pytest.raises(ValueError, match="MPS devices have no float64"):
        check_precision("fp64", "mps")


@pytest.mark.parametrize("module", ["sac", "td3"])
def test_an_fp64_run_trains_and_saves_every_tensor_in_float64(tmp_path: Path, module: str) -> None:
    """Networks, targets, optimiser state and temperature of a whole run are float64, the
    run's numbers are finite, and torch's default dtype is float32 again afterwards."""
    if module == "sac":
        cfg_cls, run = SACConfig, train
        extra: dict[str, Any] = dict(algo="ace", causal_sample_size=120, causal_interval=120, reset_interval=40,
                                     reset_start=20, causal_method="reward-ols")
    else:
        from integrations.td3_ace import train as run
        cfg_cls, extra = TD3Config, dict(algo="ace-td3", causal_sample_size=120, causal_interval=120,
                                          causal_method="reward-ols")
    cfg = cfg_cls(env="SyntheticCausal-v0", total_steps=300, learning_starts=100, hidden=16, batch_size=16,
                  eval_every=300, eval_episodes=1, log_every=100, progress=False, device="cpu", threads=1,
                  precision="fp64", out=str(tmp_path / "run"), **extra)
    import ace_plug.synthetic  # noqa: F401 - registers SyntheticCausal-v0

    summary = run(cfg)
    assert torch.get_default_dtype() is torch.float32
    agent = summary["agent"]
    floats = [t for t in agent.actor.state_dict().values() if t.is_floating_point()]
    floats += [t for t in agent.critic.state_dict().values() if t.is_floating_point()]
    assert floats and all(t.dtype is torch.float64 for t in floats)
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["agent"]
    adam_moments = [v for key, opt in state.items() if key.endswith("_opt") for s in opt["state"].values()
                    for k, v in s.items() if k in ("exp_avg", "exp_avg_sq")]
    assert adam_moments and all(m.dtype is torch.float64 for m in adam_moments)
    assert math.isfinite(summary["last_eval"]["return_mean"])
    if module == "sac":
        assert agent.log_alpha.dtype is torch.float64 and agent.ace.causal_tracker.history  # a fit happened
