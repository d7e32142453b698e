"""integrations/common/fast.py: the fast update's pieces give the reference numbers (issue 28).

Tolerances: fused vs loop Adam within 1e-12 (float64) / 1e-6 (float32) after 20 steps (the
fused kernel's operation order differs in rounding only); FusedAdamStep vs ``opt.step()``
bit for bit (the same kernel); compiled vs eager losses within 1e-5 relative (float32,
inductor reorders sums); the eager standalone update vs ``SACAgent.learn`` bit for bit.
"""

from __future__ import annotations

import copy
import importlib.util
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from integrations.common import fast
from integrations.common.networks import EnsembleCritic, SquashedGaussianActor, adam, frozen

pytestmark = pytest.mark.usefixtures("one_torch_thread")
ROOT = Path(__file__).resolve().parent.parent


def _grads(seed: int, shapes: list[tuple[int, ...]], dtype: torch.dtype, steps: int) -> list[list[torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return [[torch.randn(s, generator=g, dtype=dtype) for s in shapes] for _ in range(steps)]


@pytest.mark.parametrize(("dtype", "tol"), [(torch.float64, 1e-12), (torch.float32, 1e-6)])
def test_fused_adam_matches_the_loop_adam(dtype, tol):
    shapes = [(7, 5), (5,), (3, 2, 4)]
    init = [torch.randn(s, dtype=dtype, generator=torch.Generator().manual_seed(i)) for i, s in enumerate(shapes)]
    ref = [nn.Parameter(t.clone()) for t in init]
    fus = [nn.Parameter(t.clone()) for t in init]
    opt_ref = torch.optim.Adam(ref, lr=1e-2, foreach=False)
    opt_fus = adam(fus, lr=1e-2)
    assert opt_fus.defaults["fused"]
    for grads in _grads(0, shapes, dtype, 20):
        for p, q, g in zip(ref, fus, grads, strict=True):
            p.grad, q.grad = g.clone(), g.clone()
        opt_ref.step()
        opt_fus.step()
    moved = max(float((p.detach() - t).abs().max()) for p, t in zip(ref, init, strict=True))
    assert moved > 0.1  # 20 steps of lr 1e-2 moved the weights: the comparison is not vacuous
    for p, q in zip(ref, fus, strict=True):
        torch.testing.assert_close(q, p, rtol=0.0, atol=tol)


def test_fused_adam_falls_back_for_parameters_without_a_kernel():
    opt = adam([torch.zeros(2, dtype=torch.int64)], lr=0.1)
    assert not opt.defaults.get("fused")


def _step_pair(opt_kwargs: dict, steps: int = 6) -> tuple[list[torch.Tensor], list[torch.Tensor], fast.FusedAdamStep]:
    shapes = [(4, 3), (3,)]
    a = [nn.Parameter(torch.randn(s, generator=torch.Generator().manual_seed(i))) for i, s in enumerate(shapes)]
    b = [nn.Parameter(p.detach().clone()) for p in a]
    opt_a, opt_b = torch.optim.Adam(a, **opt_kwargs), torch.optim.Adam(b, **opt_kwargs)
    direct = fast.FusedAdamStep(opt_b)
    for grads in _grads(1, shapes, torch.float32, steps):
        for p, q, g in zip(a, b, grads, strict=True):
            p.grad, q.grad = g.clone(), g.clone()
        opt_a.step()
        direct()
    return a, b, direct


def test_fused_adam_step_is_bitwise_opt_step_and_keeps_its_state():
    a, b, direct = _step_pair({"lr": 3e-3, "fused": True, "weight_decay": 0.01})
    assert direct.direct_steps == 5  # the first step initialised the state through opt.step()
    for p, q in zip(a, b, strict=True):
        torch.testing.assert_close(q, p, rtol=0.0, atol=0.0)
    state = direct.opt.state_dict()
    assert [float(s["step"]) for s in state["state"].values()] == [6.0, 6.0]
    # the state is read at every call: a reload (a resume, a soft reset's moment reset) is seen
    opt2 = torch.optim.Adam(b, lr=3e-3, fused=True, weight_decay=0.01)
    opt2.load_state_dict(state)
    assert fast.FusedAdamStep(opt2).opt.state[b[0]]["step"] == 6.0


def test_adam_step_reuses_its_kernel_arguments_only_while_the_state_is_the_same():
    """``adam_step`` keeps one stepper per optimiser with the kernel's argument lists; a
    reloaded state (a resume) or a deleted one (a soft reset's moment reset) must be seen:
    the same parameters as ``opt.step()`` of a twin optimiser bit for bit throughout."""
    torch.manual_seed(0)
    a = [nn.Parameter(torch.randn(4, 3)), nn.Parameter(torch.randn(3))]
    b = [nn.Parameter(p.detach().clone()) for p in a]
    ref, mine = torch.optim.Adam(a, lr=1e-2, fused=True), torch.optim.Adam(b, lr=1e-2, fused=True)

    def step(k: int) -> None:
        g = torch.Generator().manual_seed(k)
        for p, q in zip(a, b, strict=True):
            p.grad = torch.randn(p.shape, generator=g)
            q.grad = p.grad.clone()
        ref.step()
        fast.adam_step(mine)

    for k in range(3):
        step(k)
    assert fast._STEPPERS[mine]._plan is not None  # the arguments are kept
    saved = copy.deepcopy(ref.state_dict())
    for k in range(3, 5):
        step(k)
    ref.load_state_dict(copy.deepcopy(saved))
    mine.load_state_dict(copy.deepcopy(saved))  # a resume: new state tensors
    step(5)
    del ref.state[a[0]], mine.state[b[0]]  # a soft reset's moment reset of one parameter
    for k in range(6, 9):
        step(k)
    for p, q in zip(a, b, strict=True):
        torch.testing.assert_close(q, p, rtol=0.0, atol=0.0)
    assert float(mine.state[b[0]]["step"]) == 3.0 and float(mine.state[b[1]]["step"]) == 7.0
    assert fast._STEPPERS[mine].direct_steps == 7  # the first step and the one after the reset: opt.step()


@pytest.mark.parametrize("kwargs", [{"lr": 1e-2}, {"lr": 1e-2, "fused": True, "amsgrad": True},
                                    {"lr": torch.tensor(1e-2), "fused": True}])
def test_fused_adam_step_falls_back_to_opt_step(kwargs):
    a, b, direct = _step_pair(kwargs)
    assert direct.direct_steps == 0
    for p, q in zip(a, b, strict=True):
        torch.testing.assert_close(q, p, rtol=0.0, atol=0.0)


def test_zero_grad_and_polyak():
    w = nn.Linear(3, 2)
    w(torch.ones(1, 3)).sum().backward()
    fast.zero_grad_(w.parameters())
    assert all(p.grad is None for p in w.parameters())
    src, tgt = nn.Linear(3, 2), nn.Linear(3, 2)
    expect = [0.9 * t.detach() + 0.1 * s.detach() for t, s in zip(tgt.parameters(), src.parameters(), strict=True)]
    fast.polyak_(tgt, src, 0.1)
    for t, e in zip(tgt.parameters(), expect, strict=True):
        torch.testing.assert_close(t.detach(), e, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="tensors"):
        fast.polyak_([torch.zeros(1)], [], 0.1)


def test_update_flops_is_the_hand_count():
    # actor 17-64-64-12, critics 23-64-64-1 (x2), batch 128: 2 B i o per product
    actor = [2 * 128 * i * o for i, o in ((17, 64), (64, 64), (64, 12))]
    critic = [2 * 128 * i * o for i, o in ((23, 64), (64, 64), (64, 1))]
    target = sum(actor) + 2 * sum(critic)  # forward only
    critic_step = 2 * (sum(critic) + sum(critic) + critic[1] + critic[2])  # fwd, dW, dX (not into the data)
    actor_step = (sum(actor) + sum(actor) + actor[1] + actor[2]  # actor: fwd, dW, dX (not into s)
                  + 2 * (sum(critic) + sum(critic)))  # frozen critics: fwd, dX all the way to the action
    assert fast.update_flops(17, 6, 64, 2, 128) == target + critic_step + actor_step == 22_364_160
    assert fast.update_flops(17, 6, 64, 2, 128, policy_update=False) == target + critic_step
    with pytest.raises(ValueError):
        fast.mlp_flops([3], 4, weight_grad=True, input_grad=False)


def test_matmul_rate_is_a_positive_rate():
    rate = fast.matmul_rate([(1, 32, 16, 32), (2, 32, 32, 32)], seconds=0.02, repeats=3)
    assert np.isfinite(rate) and rate > 0.01
    with pytest.raises(ValueError):
        fast.matmul_rate([])


def _nets(seed: int = 0) -> tuple[SquashedGaussianActor, EnsembleCritic, torch.Tensor]:
    torch.manual_seed(seed)
    return SquashedGaussianActor(5, 3, hidden=(16, 16)), EnsembleCritic(5, 3, 2, hidden=(16, 16)), torch.tensor(0.1)


def test_compile_or_eager_falls_back_with_one_warning(monkeypatch):
    actor, critic, log_alpha = _nets()
    obs, noise, w = torch.randn(8, 5), torch.randn(8, 3), torch.tensor([1.5, 1.0, 0.5])
    expect = fast.sac_actor_loss(actor, critic, obs, noise, w, log_alpha, -3.0)

    def broken(*args, **kwargs):  # what a missing C++ compiler looks like: the first call raises
        def call(*a, **k):
            raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    f = fast.compile_or_eager(fast.sac_actor_loss, name="actor loss")
    assert f.is_compiled  # until the first call finds out
    with pytest.warns(RuntimeWarning, match=r"torch.compile of actor loss failed .*InvalidCxxCompiler") as rec:
        got = f(actor, critic, obs, noise, w, log_alpha, -3.0)
    assert len(rec) == 1 and not f.is_compiled and isinstance(f.failure, RuntimeError)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        again = f(actor, critic, obs, noise, w, log_alpha, -3.0)
    for x, y, z in zip(got, again, expect, strict=True):
        torch.testing.assert_close(x, z, rtol=0.0, atol=0.0)
        torch.testing.assert_close(y, z, rtol=0.0, atol=0.0)

    def raising(*args, **kwargs):  # torch.compile itself refuses (an unsupported platform)
        raise RuntimeError("Dynamo is not supported on this Python")

    monkeypatch.setattr(torch, "compile", raising)
    with pytest.warns(RuntimeWarning, match="not supported"):
        g = fast.compile_or_eager(lambda x: x + 1, name="plus one")
    assert float(g(torch.zeros(()))) == 1.0 and not g.is_compiled
    with pytest.raises(ValueError, match="mode"):
        fast.compile_or_eager(lambda x: x, mode="fastest")


def test_compile_or_eager_without_a_cxx_compiler_warns_once_and_runs_eagerly(monkeypatch, tmp_path):
    """The real failure, not a mock: inductor pointed at a C++ compiler that does not exist
    (as on a machine without one); an empty cache, so nothing compiled before can be reused."""
    import torch._inductor.config as inductor_config

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    torch._dynamo.reset()
    f = fast.compile_or_eager(lambda x: torch.tanh(x) * 3.0 + x.exp().sum() - 0.25, name="toy loss")
    x = torch.linspace(-1.0, 1.0, 5)
    with inductor_config.patch({"cpp.cxx": ("/nonexistent/g++",)}), warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        got, again = f(x), f(x)
    ours = [w for w in rec if "torch.compile of toy loss failed" in str(w.message)]
    assert len(ours) == 1 and issubclass(ours[0].category, RuntimeWarning)
    assert "C++ compiler" in str(ours[0].message) and not f.is_compiled
    expect = torch.tanh(x) * 3.0 + x.exp().sum() - 0.25
    torch.testing.assert_close(got, expect, rtol=0.0, atol=0.0)
    torch.testing.assert_close(again, expect, rtol=0.0, atol=0.0)
    torch._dynamo.reset()


def test_eager_sac_losses_are_the_agents(tmp_path):
    """The pure losses with the noise drawn outside give SACAgent's numbers exactly: a
    standalone eager update (benchmarks/bench_update.py) equals SACAgent.learn for 4 updates."""
    import gymnasium as gym

    from integrations.common.buffer import ReplayBuffer
    from integrations.sac_ace import SACAgent, SACConfig

    spec = importlib.util.spec_from_file_location("bench_update", ROOT / "benchmarks" / "bench_update.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_update", bench)
    spec.loader.exec_module(bench)
    rng = np.random.default_rng(0)
    n = 64
    data = [rng.normal(size=(n, 5)).astype(np.float32), rng.uniform(-1, 1, (n, 3)).astype(np.float32),
            rng.normal(size=n).astype(np.float32), rng.normal(size=(n, 5)).astype(np.float32),
            (rng.uniform(size=n) < 0.1).astype(np.float32), np.zeros(n, np.float32)]

    def agent() -> tuple[SACAgent, ReplayBuffer]:
        torch.manual_seed(3)
        cfg = SACConfig(algo="ace", hidden=16, layers=2, batch_size=16, target_update_interval=1, device="cpu",
                        progress=False, out=str(tmp_path), gradients="autograd")  # the loss.backward() agent
        a = SACAgent(5, gym.spaces.Box(-1.0, 1.0, (3,), np.float32), cfg, torch.device("cpu"))
        a.ace.set_weights(torch.tensor([1.6, 0.9, 0.5]))  # non-uniform causal weights: ACE's term matters
        buf = ReplayBuffer(5, 3, n, seed=0)
        buf.add(*data)
        return a, buf

    (today, buf_a), (other, buf_b) = agent(), agent()
    fast_path = bench.StandaloneSAC(other, direct_steps=True)
    for _ in range(4):
        torch.manual_seed(11)  # both updates draw their noise from the same stream position
        m_a = today.learn(buf_a.sample(16))
        torch.manual_seed(11)
        m_b = fast_path.learn(buf_b.sample(16))
        torch.testing.assert_close(m_b["critic_loss"], m_a["critic_loss"], rtol=0.0, atol=0.0)
        torch.testing.assert_close(m_b["actor_loss"], m_a["actor_loss"], rtol=0.0, atol=0.0)
    for key in ("actor", "critic", "critic_target"):
        for p, q in zip(getattr(today, key).parameters(), getattr(other, key).parameters(), strict=True):
            torch.testing.assert_close(q, p, rtol=0.0, atol=0.0)
    torch.testing.assert_close(other.log_alpha, today.log_alpha, rtol=0.0, atol=0.0)
    assert (other.updates, other.critic_updates, other.polyak_updates) == (today.updates, today.critic_updates, 4)


def _compiled_actor_loss_agrees(backend: str, rtol: float, atol: float) -> None:
    from torch._dynamo.utils import counters

    actor, critic, log_alpha = _nets(1)
    log_alpha.requires_grad_(True)
    obs, noise = torch.randn(8, 5), torch.randn(8, 3)
    compiled = fast.compile_or_eager(fast.sac_actor_loss, name="actor loss", backend=backend)
    graphs = counters["stats"]["unique_graphs"]
    for w in (torch.ones(3), torch.tensor([1.7, 0.8, 0.5])):
        results = []
        for f in (fast.sac_actor_loss, compiled):
            actor.zero_grad(set_to_none=True)
            log_alpha.grad = None
            with frozen(critic):
                a_loss, t_loss, lp = f(actor, critic, obs, noise, w, log_alpha, -3.0)
            (a_loss + t_loss).backward()
            results.append([a_loss.detach(), t_loss.detach(), lp] + [p.grad.clone() for p in actor.parameters()]
                           + [log_alpha.grad.clone()])
        assert compiled.is_compiled, compiled.failure
        for x, y in zip(*results, strict=True):
            torch.testing.assert_close(y, x, rtol=rtol, atol=atol)
        assert all(float(g.abs().max()) > 0 for g in results[0][3:])  # real gradients were compared
    assert counters["stats"]["unique_graphs"] - graphs == 1  # one graph, no break; new weights reused it
    assert all(p.grad is None for p in critic.parameters())  # the frozen critic got no gradients
    torch._dynamo.reset()


def test_actor_loss_compiles_to_one_graph_that_survives_weight_refits():
    """fullgraph capture (no graph break) of the actor + temperature loss through
    AOTAutograd without code generation (a few seconds): the causal weights are an input,
    so a refit's new weights reuse the graph; values and gradients as eager."""
    _compiled_actor_loss_agrees("aot_eager", rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_compiled_actor_loss_matches_eager_with_inductor():
    """The real compiler (~10 s idle, up to 90 s on a loaded 2-core machine): values and
    gradients within 1e-5 relative (inductor's fused kernels round differently)."""
    _compiled_actor_loss_agrees("inductor", rtol=1e-5, atol=1e-6)
