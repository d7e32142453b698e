"""The GPU check (``benchmarks/gpu_check.py``) and the tests it runs on a GPU.

Two kinds of test live here:

* the check itself, on any machine: without CUDA it refuses at once and writes nothing, its
  dry run names every part and a test selection that pytest collects, its commands parse
  as the agent and the benchmark parse them, and a failing or slow part is recorded while
  the others still run;
* ``test_cuda_*``: what only a CUDA device can show (the agents, a population, the
  benchmark, the plug-ins and the random streams on the GPU). They skip without CUDA; the
  check's ``tests`` part runs exactly the tests named ``*cuda*`` in ``tests/``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "gpu_check.py"
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(),
                                reason="needs a CUDA device (benchmarks/gpu_check.py runs these on one)")

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _load(name: str, path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.fixture()
def check(monkeypatch):  # type: ignore[no-untyped-def]
    return _load("gpu_check", SCRIPT, monkeypatch)


def _script(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})})


def _args(check, tmp_path: Path, *extra: str) -> argparse.Namespace:  # type: ignore[no-untyped-def]
    """The namespace main() would build, with every output under ``tmp_path``."""
    return argparse.Namespace(work=str(tmp_path / "work"), results=str(tmp_path / "gpu_check.md"),
                              bench_out=str(tmp_path / "precision_cuda"), wheels=None, export=None, only=None,
                              budget=560.0, command="python benchmarks/gpu_check.py " + " ".join(extra))


# ----------------------------------------------------------------------------- the check, on any machine


def test_without_a_gpu_the_check_refuses_at_once_and_writes_nothing(tmp_path) -> None:
    defaults = [ROOT / "benchmarks" / "results" / n for n in ("gpu_check.md", "precision_cuda.md", "precision_cuda.json")]
    defaults.append(ROOT / "benchmarks" / "_runs" / "gpu_check")

    def stamps() -> list[float | None]:
        return [p.stat().st_mtime_ns if p.exists() else None for p in defaults]

    before = stamps()
    out = _script("--export", str(tmp_path / "e"), env={"CUDA_VISIBLE_DEVICES": ""})  # the default paths
    assert out.returncode == 2, out.stderr
    assert out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("gpu_check: no CUDA device (torch ") and "nothing was run or written" in line
    assert list(tmp_path.iterdir()) == [] and stamps() == before


def test_the_dry_run_prints_every_part_and_a_real_test_selection(tmp_path) -> None:
    out = _script("--dry-run", "--work", str(tmp_path / "w"), "--results", str(tmp_path / "r.md"),
                  env={"CUDA_VISIBLE_DEVICES": ""})
    assert out.returncode == 0, out.stderr
    assert list(tmp_path.iterdir()) == []  # a dry run writes nothing
    lines = out.stdout.splitlines()
    parts = [m.group(1) for line in lines if (m := re.match(r"\[([\w-]+)\] \(at most \d+ s\) ", line))]
    assert parts == ["nvidia-smi", "torch", "imports", "tests", "bench", "ace", "population"]
    (tests_line,) = [line for line in lines if line.startswith("[tests]")]
    (selection,) = [line for line in lines if line.startswith("# tests: ")]
    ids = selection.split(": ", 2)[2].split()
    assert ids and all(i in tests_line.split() for i in ids)
    # every id is a test pytest collects (not run here: collecting only)
    collected = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *ids],
                               cwd=ROOT, capture_output=True, text=True, timeout=120,
                               env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert collected.returncode == 0, collected.stdout[-2000:]
    nodes = [line for line in collected.stdout.splitlines() if "::" in line]
    assert {n.split("[", 1)[0] for n in nodes} == set(ids)
    assert len(nodes) >= 9 and all("::test_cuda_" in n for n in nodes)
    bench = next(line for line in lines if line.startswith("[bench]"))
    assert "--device cuda" in bench and "--out benchmarks/results/precision_cuda" in bench
    assert "--population 4" in next(line for line in lines if line.startswith("[population]"))


def test_the_selection_is_every_test_function_of_that_name(check) -> None:
    # an independent reading of the files: `def test_...cuda...(` at any indentation
    pattern = re.compile(r"^\s*(?:async\s+)?def (test\w*cuda\w*)\(", re.M | re.I)
    expected = {(p.name, name) for p in (ROOT / "tests").glob("test_*.py")
                for name in pattern.findall(p.read_text(encoding="utf-8"))}
    found = check.cuda_tests()
    assert {(i.split("::")[0].removeprefix("tests/"), i.rsplit("::", 1)[1]) for i in found} == expected
    assert len(found) >= 8


def test_the_runs_and_the_benchmark_parse_as_their_scripts_parse_them(check, tmp_path, monkeypatch) -> None:
    from integrations.common.config import parse_config
    from integrations.sac_ace import SACConfig

    parts = {p.name: p for p in check.plan(_args(check, tmp_path))}
    for name, population in (("ace", 1), ("population", 4)):
        argv = list(parts[name].argv)
        assert argv[1].endswith("integrations/sac_ace.py")
        cfg = parse_config(SACConfig, argv[2:])
        assert (cfg.device, cfg.env, cfg.total_steps, cfg.population) == ("cuda", "HalfCheetah-v5", 3000, population)
        assert cfg.learning_starts < cfg.total_steps and cfg.precision == "auto" and cfg.threads == "auto"
        assert cfg.out == str(parts[name].out)
    bench = _load("bench_precision", ROOT / "benchmarks" / "bench_precision.py", monkeypatch)
    assert check.SIZES == bench.SIZES
    argv = list(parts["bench"].argv)[2:]
    with pytest.raises(SystemExit) as exit_:  # no CUDA: refused with a clear line
        monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
        bench.main(argv)
    assert exit_.value.code == 2
    seen = []

    def measure(agent, size, population, threads, args):  # type: ignore[no-untyped-def]
        seen.append(args)
        raise KeyboardInterrupt  # parsed: stop before anything is built

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(bench, "measure", measure)
    with pytest.raises(KeyboardInterrupt):
        bench.main(argv)
    (args,) = seen
    assert args.device == "cuda" and args.sizes == list(bench.SIZES) and args.agents == list(bench.AGENTS)
    assert args.population == [1, 8] and args.out == str(tmp_path / "precision_cuda")


def test_a_failing_or_slow_part_is_recorded_and_the_others_still_run(check, tmp_path, capsys) -> None:
    py = sys.executable
    parts = [check.Part("first", (py, "-c", "print('one'); print('two')"), 30, "prints"),
             check.Part("broken", (py, "-c", "import sys; print('about to fail'); sys.exit(3)"), 30, "exits 3"),
             check.Part("slow", (py, "-c", "import time; print('sleeping', flush=True); time.sleep(60)"), 1.5, "sleeps"),
             check.Part("missing", ("no-such-program-gpu-check",), 30, "cannot start"),
             check.Part("last", (py, "-c", "print('still ran')"), 30, "prints")]
    args = _args(check, tmp_path)
    args.export = str(tmp_path / "export")
    rc = check.run_all(parts, args, {"GPU": "none (a test)"})
    assert rc == 1
    printed = capsys.readouterr().out.splitlines()
    assert printed[-1].startswith("gpu_check: 2 of 5 parts passed; failed: broken, slow, missing; wrote ")
    text = (tmp_path / "gpu_check.md").read_text()
    assert "**failed: broken, slow, missing** (2 of 5 parts passed)" in text
    assert "| broken | failed: exit status 3 |" in text and "| slow | failed: timed out after 2 s |" in text
    assert "| missing | failed: could not start" in text and "| last | passed |" in text
    assert "about to fail" in text and "sleeping" in text  # a failed part's last lines
    assert sorted(p.name for p in (tmp_path / "export").iterdir()) == ["gpu_check.md", "gpu_check_logs.tar.gz"]
    # a part the budget cannot fit is recorded as not run
    args.budget = 6.0
    assert check.run_all([parts[2], parts[0]], args) == 1
    assert "| first | failed: not run, " in (tmp_path / "gpu_check.md").read_text()


def test_the_results_file_takes_the_runs_resolved_plan_and_last_evaluation(check, tmp_path) -> None:
    import json

    member = tmp_path / "work" / "population" / "seed_1"
    member.mkdir(parents=True)
    (member / "config.json").write_text(json.dumps({
        "device": "cuda", "hidden": 512, "layers": 2, "batch_size": 512,
        "resolved": {"precision": "bf16", "gradients": {"critic": "closed form, bf16 matmuls (ensemble MSE)"}}}))
    (member / "eval.csv").write_text("step,return_mean,return_std,length_mean,success_rate\n1500,-3.0,1.0,1000,nan\n"
                                     "3000,-1.25,0.5,1000,nan\n")
    (member / "fits.csv").write_text("step,weights\n1000,x\n2000,x\n")
    lines = check._run_summary(tmp_path / "work" / "population")
    assert lines[0].endswith("seed_1`: device cuda, 512x2 / batch 512; resolved: precision: bf16")
    assert lines[1] == "  - gradients: critic: closed form, bf16 matmuls (ensemble MSE)"
    assert lines[2] == ("  - `seed_1`: last evaluation at step 3000: return -1.2 (std 0.5; 2 evaluations); 2 causal fits, "
                        "0 soft resets")
    pytest_out = ["....s", "SKIPPED [1] tests/x.py:3: needs a CUDA device", "4 passed, 1 skipped in 3.21s"]
    assert check._test_lines(pytest_out) == pytest_out[1:]


def test_download_wheels_pins_the_versions_installed_here(tmp_path) -> None:
    import importlib.metadata

    out = _script("--download-wheels", str(tmp_path / "whl"), "--dry-run")
    assert out.returncode == 0, out.stderr
    assert list(tmp_path.iterdir()) == []
    for name in ("gymnasium", "mujoco"):
        assert f"{name}=={importlib.metadata.version(name)}" in out.stdout
    assert "--python-version=3.12" in out.stdout and "--only-binary=:all:" in out.stdout


# ----------------------------------------------------------------------------- on a CUDA device

OBS, ACT = 17, 6


def _buffer(n: int = 2000, seed: int = 0):  # type: ignore[no-untyped-def]
    from integrations.common.buffer import ReplayBuffer

    rng = np.random.default_rng(seed)
    buf = ReplayBuffer(OBS, ACT, n, seed=seed)
    buf.add(rng.normal(size=(n, OBS)), rng.uniform(-1, 1, (n, ACT)), rng.normal(size=n), rng.normal(size=(n, OBS)),
            np.zeros(n), np.zeros(n))
    return buf


@needs_cuda
@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_cuda_sac_updates_and_acts_on_the_gpu(precision) -> None:
    import gymnasium as gym

    from integrations.sac_ace import SACAgent, SACConfig

    space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)
    cfg = SACConfig(algo="ace", hidden=64, batch_size=64, device="cuda", progress=False, precision=precision)
    agent = SACAgent(OBS, space, cfg, torch.device("cuda"))
    buf = _buffer()
    before = [p.detach().clone() for p in agent.critic.parameters()]
    for _ in range(5):
        metrics = agent.update(buf)
    for net in (agent.actor, agent.critic, agent.critic_target):
        for p in net.parameters():
            assert p.device.type == "cuda" and p.dtype == torch.float32 and bool(torch.isfinite(p).all())
    assert any(not torch.equal(b, p) for b, p in zip(before, agent.critic.parameters(), strict=True))
    for k, v in metrics.items():
        if isinstance(v, torch.Tensor):
            assert bool(torch.isfinite(v).all()), k
    plan = agent.plan.record()
    want = "closed form (" if precision == "fp32" else "closed form, bf16 matmuls"
    assert plan and all(x.startswith(want) for k, x in plan.items() if k != "act"), plan
    assert plan["act"].startswith("closed form (")  # acting: in the parameters' dtype
    action = agent.act(np.zeros(OBS, np.float32))
    assert isinstance(action, np.ndarray) and action.shape == (ACT,) and space.contains(action.astype(np.float32))


@needs_cuda
def test_cuda_closed_forms_equal_autograd_on_the_gpu() -> None:
    from integrations.sac_ace import SACAgent, SACConfig
    from tests.test_analytic import OBS as A_OBS
    from tests.test_analytic import SPACE, _assert_same_update, _data

    pair = []
    for grads in ("analytic", "autograd"):
        torch.manual_seed(5)
        cfg = SACConfig(algo="ace", hidden=16, layers=2, batch_size=24, device="cuda", progress=False, gradients=grads)
        agent = SACAgent(A_OBS, SPACE, cfg, torch.device("cuda"))
        agent.ace.set_weights(torch.tensor([1.7, 0.8, 0.5]))
        from integrations.common.buffer import ReplayBuffer

        buf = ReplayBuffer(A_OBS, 3, 96, seed=0)
        buf.add(*_data())
        pair.append((agent, buf))
    assert pair[0][0].analytic and not pair[1][0].analytic
    _assert_same_update(pair, grad_tol=1e-4, param_tol=5e-5)  # float32 on the GPU's kernels


@needs_cuda
def test_cuda_population_member_k_follows_the_single_run_of_seed_plus_k(tmp_path) -> None:
    import dataclasses

    from integrations.sac_ace import SACConfig, train
    from tests.test_population import TINY, _params

    cfg = SACConfig(**TINY, algo="ace", total_steps=300, seed=4, population=2, device="cuda", out=str(tmp_path / "p2"))
    population = train(cfg)["population"]
    for k in range(2):
        single = train(dataclasses.replace(cfg, population=1, seed=4 + k, out=str(tmp_path / f"s{k}")))
        a, m = single["agent"], population.members[k]
        assert m.ace.updates == a.ace.updates == 200
        for p1, p2 in zip(_params(a), _params(m), strict=True):
            assert p2.device.type == "cuda"
            torch.testing.assert_close(p2, p1, rtol=0, atol=1e-4)
        assert [e.update for e in m.ace.ace_reset.history] == [e.update for e in a.ace.ace_reset.history]
        assert [e.eta for e in m.ace.ace_reset.history] == pytest.approx([e.eta for e in a.ace.ace_reset.history],
                                                                         abs=1e-5)
        np.testing.assert_allclose(m.ace.weights.cpu().numpy(), a.ace.weights.cpu().numpy(), atol=1e-4)


@needs_cuda
def test_cuda_bench_precision_quick_run_times_the_gpu(tmp_path, monkeypatch) -> None:
    import json

    bench = _load("bench_precision", ROOT / "benchmarks" / "bench_precision.py", monkeypatch)
    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # keep this process's threads
    record = bench.main(["--quick", "--device", "cuda", "--agents", "sac", "cql", "--population", "1", "2",
                         "--out", str(tmp_path / "p")])
    saved = json.loads((tmp_path / "p.json").read_text())
    assert [(r["agent"], r["P"]) for r in saved["results"]] == [("sac", 1), ("sac", 2), ("cql", 1)]
    assert saved["machine"]["device"] == "cuda" and saved["machine"]["gpu"]["name"] == torch.cuda.get_device_name(0)
    for row in record["results"]:
        assert all(r > 0 for r in row["matmul_gflops"].values()) and row["fp32"] > 0 and row["bf16"] > 0
        assert all(x.startswith("autograd") for x in row["plans"]["bf16-autocast"].values())
    assert all(x.startswith("closed form, bf16 matmuls") for k, x in record["results"][0]["plans"]["bf16"].items()
               if k != "act")
    assert "\nGPU: " in (tmp_path / "p.md").read_text()


@needs_cuda
def test_cuda_precision_auto_takes_bf16_for_wide_networks() -> None:
    from integrations.common.precision import choose_precision

    wide = choose_precision("auto", device="cuda", width=512, batch=512)
    assert wide.precision == ("bf16" if torch.cuda.is_bf16_supported() else "fp32"), wide.why
    assert choose_precision("auto", device="cuda", width=64, batch=128).precision == "fp32"


@needs_cuda
def test_cuda_plug_ins_follow_gpu_tensors_and_agree_with_the_cpu() -> None:
    import copy

    from torch import nn

    from ace_plug import causal_entropy, causal_log_prob, causal_noise_std, gradient_dormancy

    lp = torch.randn(32, ACT, dtype=torch.float64)
    w = [1.5, 0.5, 1.0, 2.0, 0.25, 0.75]
    gpu = causal_log_prob(lp.cuda(), w)
    assert gpu.device.type == "cuda" and gpu.dtype == torch.float64
    torch.testing.assert_close(gpu.cpu(), causal_log_prob(lp, w))
    torch.testing.assert_close(causal_entropy(lp.cuda(), w).cpu(), causal_entropy(lp, w))
    std = causal_noise_std(0.3, torch.tensor(w, device="cuda"))
    assert std.device.type == "cuda"
    torch.testing.assert_close(std.cpu(), causal_noise_std(0.3, torch.tensor(w)))
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(OBS, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 1))
    net(torch.randn(128, OBS)).square().mean().backward()
    on_gpu = copy.deepcopy(net).cuda()
    for p, q in zip(net.parameters(), on_gpu.parameters(), strict=True):
        q.grad = p.grad.cuda()
    assert gradient_dormancy(on_gpu) == pytest.approx(gradient_dormancy(net), abs=1e-12)


@needs_cuda
def test_cuda_seeded_resets_repeat_and_leave_the_gpu_stream_alone() -> None:
    from torch import nn

    from ace_plug import soft_reset
    from ace_plug.dormancy import fresh_init

    net = nn.Sequential(nn.Linear(OBS, 64), nn.ReLU(), nn.Linear(64, ACT)).cuda()
    state = torch.cuda.get_rng_state()
    a, b = fresh_init(net, generator=7), fresh_init(net, generator=7)
    for p, q, r in zip(a.parameters(), b.parameters(), net.parameters(), strict=True):
        assert p.device.type == "cuda" and torch.equal(p, q) and not torch.equal(p, r)
    assert torch.equal(torch.cuda.get_rng_state(), state)  # the run's own GPU stream is untouched
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.randn(64, OBS, device="cuda")).square().mean().backward()
    opt.step()
    eta = soft_reset(net, opt, generator=3)
    assert 0.0 <= eta <= 0.8
    assert all(p.device.type == "cuda" and bool(torch.isfinite(p).all()) for p in net.parameters())


@needs_cuda
def test_cuda_checkpoint_rng_state_restores_the_gpu_stream() -> None:
    from integrations.common.checkpoint import rng_state, set_rng_state

    state = rng_state()
    assert "cuda" in state
    x = torch.randn(8, device="cuda")
    set_rng_state(state)
    assert torch.equal(torch.randn(8, device="cuda"), x)
