"""The examples run end to end at a tiny size: values, not just exit codes (issue 20)."""

from __future__ import annotations

import importlib.util
import math
import re
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch

import ace_plug

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


class _StepSpy:
    """Wraps DormancyGuidedReset.step: records, at each call, what the rule says must hold."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.calls: list[dict[str, object]] = []
        original = ace_plug.DormancyGuidedReset.step
        spy = self

        def step(schedule: ace_plug.DormancyGuidedReset):  # type: ignore[no-untyped-def]
            first = next(schedule.policy.parameters())
            state = schedule.policy_optim.state.get(first, {}) if schedule.policy_optim is not None else {}
            spy.calls.append({
                "has_grad": all(p.grad is not None for p in schedule.policy.parameters()),
                "adam_steps": int(state["step"]) if "step" in state else 0,
                "updates_since_reset": schedule.updates + 1 - (schedule.history[-1].update if schedule.history else 0),
            })
            return original(schedule)

        monkeypatch.setattr(ace_plug.DormancyGuidedReset, "step", step)


def _assert_rule_followed(spy: _StepSpy) -> None:
    """step() after backward() (gradients held) and after optimizer.step() (Adam counted this update)."""
    assert spy.calls
    for call in spy.calls:
        assert call["has_grad"]
        assert call["adam_steps"] == call["updates_since_reset"]  # the optimiser stepped before every call


def test_cleanrl_example_fits_weights_resets_and_keeps_b_by_1(monkeypatch: pytest.MonkeyPatch) -> None:
    module = _load("cleanrl_sac_ace")
    spy = _StepSpy(monkeypatch)
    args = module.Args(
        env_id="HalfCheetah-v5", total_timesteps=160, learning_starts=60, batch_size=32, hidden=32,
        causal_sample_size=80, causal_interval=80, causal_method="reward-ols",
        reset_interval=50, reset_start=50, log_every=0, cuda=False, seed=1,
    )
    out = module.train(args)
    assert out["steps"] == 160
    # policy updates: 2 every 2nd step after learning_starts -> 100; resets at 50 and 100
    assert out["policy_updates"] == 100
    assert [e.update for e in out["resets"]] == [50, 100]
    assert all(e.reset and 0.0 <= e.eta <= 0.8 and e.eta == min(e.dormancy, 0.8) for e in out["resets"])
    # refits at 80 and 160 transitions; the weights left all-ones and still sum to dim A = 6
    w = out["weights"]
    assert out["fits"] == 2 and w.shape == (6,)
    assert not np.allclose(w, 1.0) and abs(float(w.sum()) - 6.0) < 1e-4
    losses = out["losses"]
    assert len(losses["qf_loss"]) == 100 and len(losses["actor_loss"]) == 100 == len(losses["alpha_loss"])
    assert all(math.isfinite(x) for v in losses.values() for x in v)
    assert 0.0 < out["alpha"] < 0.2  # autotuned down from 0.2 on a 6-dim action
    _assert_rule_followed(spy)


def test_cleanrl_example_log_probs_are_b_by_1() -> None:
    module = _load("cleanrl_sac_ace")
    low, high = np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32)
    actor = module.Actor(3, 2, 8, low, high)
    pi = actor.get_action(torch.randn(5, 3))
    log_pi = ace_plug.causal_log_prob(pi.log_prob, torch.tensor([1.5, 0.5]), keepdim=True)
    q = module.SoftQNetwork(3, 2, 8)(torch.randn(5, 3), pi.action)
    assert pi.log_prob.shape == (5, 2) and log_pi.shape == q.shape == (5, 1)
    assert bool((pi.action.abs() <= torch.tensor([2.0, 1.0])).all())


def test_cleanrl_example_argparse_is_built_from_the_dataclass() -> None:
    module = _load("cleanrl_sac_ace")
    args = module.parse_args(["--env-id", "Pendulum-v1", "--reset-interval", "50", "--autotune", "false",
                              "--tanh-correction", "epsilon"])
    assert isinstance(args, module.Args)
    got = (args.env_id, args.reset_interval, args.autotune, args.tanh_correction)
    assert got == ("Pendulum-v1", 50, False, "epsilon")
    assert args.seed == module.Args().seed and args.q_lr == module.Args().q_lr
    docs = module._field_docs(module.Args)
    import dataclasses

    assert set(docs) == {f.name for f in dataclasses.fields(module.Args)}  # every field has a docstring
    assert "N_c" in docs["causal_sample_size"]


@pytest.mark.slow
def test_custom_loop_steps_the_optimizer_then_the_reset(monkeypatch: pytest.MonkeyPatch) -> None:
    spy = _StepSpy(monkeypatch)
    observed = []
    original_observe = ace_plug.ACE.observe
    monkeypatch.setattr(ace_plug.ACE, "observe", lambda ace, *a: observed.append(1) or original_observe(ace, *a))
    out = _load("custom_loop").main(total_steps=400, random_steps=200, causal_interval=200, reset_every=100,
                                    batch_size=32, hidden=32, log_every=10**9)
    assert len(spy.calls) == 200  # one reset.step() per update, through ace.after_actor_backward()
    assert len(observed) == 400  # ace.observe on every environment step, random ones included
    assert len(out["etas"]) == 2 and all(0.0 <= e <= 0.8 for e in out["etas"])
    # fits at 200 and 400 steps; the weights rank the known effects (2.0, 1.25, 0, 0.5) and sum to dim A
    assert out["fits"] == 2 and abs(float(out["weights"].sum()) - 4.0) < 1e-4
    assert int(np.argmax(out["weights"])) == 0 and int(np.argmin(out["weights"])) == 2
    _assert_rule_followed(spy)


def test_soft_reset_loop_resets_by_the_dormancy_of_the_last_update() -> None:
    log = _load("soft_reset_loop").main(phases=2, steps_per_phase=40, tau=0.025, seed=0)
    assert [row["phase"] for row in log] == [0, 1]
    for row in log:
        assert 0.0 <= row["dormancy_before"] <= 1.0 and 0.0 <= row["dormancy_after"] <= 1.0
        # eta is the clipped dormancy of the very gradients measured before the reset
        assert row["eta"] == pytest.approx(min(row["dormancy_before"], 0.8))
        assert math.isfinite(row["loss"])


def _torchrl_args(module: ModuleType, **overrides: object) -> object:
    settings: dict[str, object] = dict(
        total_frames=300, frames_per_batch=50, init_random_frames=100, updates_per_batch=4, batch_size=32,
        hidden=32, causal_sample_size=100, causal_interval=100, causal_method="reward-ols",
        reset_interval=10, reset_start=10, seed=1,
    )
    settings.update(overrides)
    return module.Args(**settings)


def test_torchrl_example_prints_its_log_line(capsys: pytest.CaptureFixture[str]) -> None:
    """Logging on, as a user runs it: every batch with updates prints frames, updates, w and resets."""
    pytest.importorskip("torchrl")
    module = _load("torchrl_sac_ace")
    out = module.train(_torchrl_args(module, log_every=1))
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("frames ")]
    # batches end at frames 50, 100, ..., 300; updates (4 per batch) from the batch at frame 100 on
    assert [line.split()[1:4:2] for line in lines] == [[str(f), str(u)] for f, u in
                                                       zip(range(100, 301, 50), range(4, 21, 4), strict=True)]
    # resets at updates 10 and 20: the count after each batch
    assert [line.split(" resets ")[1].split()[0] for line in lines] == ["0", "0", "1", "1", "2"]
    assert [e.update for e in out["resets"]] == [10, 20]
    # the weights printed last are the run's final weights (refits at 100, 200 and 300 frames)
    assert lines[-1].split(" w ")[1].split("]")[0] + "]" == str([round(float(x), 2) for x in out["weights"]])


def test_torchrl_example_says_when_the_run_is_too_short_to_update(capsys: pytest.CaptureFixture[str]) -> None:
    """--total-frames below --init-random-frames: no update, said at the start and at the end."""
    pytest.importorskip("torchrl")
    module = _load("torchrl_sac_ace")
    out = module.train(_torchrl_args(module, total_frames=150, init_random_frames=200, causal_sample_size=1000,
                                     log_every=1))
    assert out["updates"] == 0 and out["frames"] == 150
    captured = capsys.readouterr()
    start = [line for line in captured.err.splitlines() if line.startswith("note: ")]
    assert any("no gradient update can happen" in n and "200" in n and "150" in n for n in start), captured.err
    assert any("no causal fit can happen" in n and "1000" in n for n in start), captured.err
    assert "no gradient update was made" in captured.out  # and again at the end
    assert "no causal fit ran" in out["summary"]
    # a run long enough for all three gets no note
    module.train(_torchrl_args(module, total_frames=150, init_random_frames=50, updates_per_batch=1,
                               reset_interval=2, reset_start=2, log_every=0))
    assert "note: " not in capsys.readouterr().err


def test_the_loop_page_blocks_after_the_ace_session_run_alone() -> None:
    """docs/ace-in-your-loop.md: from "Settings and presets" on, each pycon block runs in a fresh
    namespace (a block that leaned on an earlier one's ``rng`` or ``actor`` fails here)."""
    import doctest
    import io
    import re

    page = (EXAMPLES.parent / "docs" / "ace-in-your-loop.md").read_text(encoding="utf-8")
    tail = page.split("## Settings and presets", 1)[1]
    blocks = re.findall(r"^```pycon\n(.*?)^```$", tail, flags=re.S | re.M)
    assert len(blocks) >= 6
    parser = doctest.DocTestParser()
    for k, block in enumerate(blocks):
        test = parser.get_doctest(block, {}, f"block {k}", "docs/ace-in-your-loop.md", 0)
        out = io.StringIO()
        runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        runner.run(test, out=out.write)
        assert test.examples and runner.failures == 0, f"block {k} does not run alone:\n{out.getvalue()}"


def test_cleanrl_example_writes_its_scalars_to_tensorboard(tmp_path: Path) -> None:
    """--tensorboard: the event file holds CleanRL's losses and ACE's weights, fits and resets, read back."""
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    module = _load("cleanrl_sac_ace")
    args = module.Args(
        env_id="HalfCheetah-v5", total_timesteps=160, learning_starts=60, batch_size=32, hidden=32,
        causal_sample_size=80, causal_interval=80, causal_method="reward-ols",
        reset_interval=50, reset_start=50, log_every=0, cuda=False, seed=1,
        tensorboard=True, log_dir=str(tmp_path), tensorboard_every=20,
    )
    out = module.train(args)
    (run,) = tmp_path.iterdir()
    assert run.name == out["run_name"]
    events = EventAccumulator(str(run))
    events.Reload()

    def scalars(tag: str) -> list[tuple[int, float]]:
        return [(e.step, e.value) for e in events.Scalars(tag)]

    tags = set(events.Tags()["scalars"])
    assert {"losses/qf_loss", "losses/actor_loss", "losses/alpha", "losses/qf1_values", "charts/SPS",
            "ace/causal_fits", "ace/soft_resets", "ace/reset_eta"} <= tags
    # losses every 20 steps once training runs (from step 61): the values this run computed at those steps
    qf = scalars("losses/qf_loss")
    assert [s for s, _ in qf] == [80, 100, 120, 140, 160]
    assert [v for _, v in qf] == pytest.approx([out["losses"]["qf_loss"][s - 61] for s, _ in qf], rel=1e-6)
    # the causal weights from step 20 on: ones until the first fit at 80, the run's final weights at 160
    assert scalars("ace/causal_fits") == [(20, 0.0), (40, 0.0), (60, 0.0), (80, 1.0), (100, 1.0), (120, 1.0),
                                          (140, 1.0), (160, 2.0)]
    for i, w in enumerate(out["weights"]):
        got = scalars(f"ace/causal_weight_{i}")
        assert got[0] == (20, 1.0) and got[-1][0] == 160 and got[-1][1] == pytest.approx(float(w), rel=1e-6)
    # soft resets at policy updates 50 and 100 (steps 110 and 160): their eta, and the count
    resets = scalars("ace/reset_eta")
    assert [s for s, _ in resets] == [110, 160]
    assert [v for _, v in resets] == pytest.approx([e.eta for e in out["resets"]], rel=1e-6)
    assert scalars("ace/soft_resets")[-1] == (160, 2.0)


def _readme_three_calls_block() -> str:
    readme = (EXAMPLES.parent / "README.md").read_text(encoding="utf-8")
    section = readme.split("## ACE in your own loop: three calls\n", 1)[1].split("\n## ", 1)[0]
    blocks = section.split("```python\n")[1:]
    assert len(blocks) == 1, "the three-calls section has one python block"
    return blocks[0].split("\n```", 1)[0]


def test_the_readme_three_calls_block_is_the_example_file_region() -> None:
    """The README's loop is examples/three_calls.py's marked region, word for word (dedented)."""
    import textwrap

    source = (EXAMPLES / "three_calls.py").read_text(encoding="utf-8")
    region = source.split("# --8<-- [start:three-calls]\n", 1)[1].split("# --8<-- [end:three-calls]", 1)[0]
    assert _readme_three_calls_block() == textwrap.dedent(region).rstrip("\n")


def test_the_readme_three_calls_block_names_twin_critics_and_defines_what_it_uses() -> None:
    """Twin critics both reset; every name the block reads is defined in it or above it in the file."""
    import ast
    import builtins

    block = _readme_three_calls_block()
    assert "others=[(q1, q_opt, q1_target), (q2, q_opt, q2_target)]" in block
    source = (EXAMPLES / "three_calls.py").read_text(encoding="utf-8")
    before, _ = source.split("# --8<-- [start:three-calls]\n", 1)
    tree = ast.parse(block)
    stored = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
    read = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    missing = {name for name in read - stored - set(dir(builtins)) if not re.search(rf"\b{name}\b", before)}
    assert missing == set()


def test_three_calls_example_learns_the_weights_and_resets_both_critics() -> None:
    module = _load("three_calls")
    calls: list[tuple[str, int]] = []
    original = ace_plug.dormancy.soft_reset

    def spy(model, *args, **kwargs):  # type: ignore[no-untyped-def]
        targets = kwargs.get("targets") or []
        calls.append((type(model).__name__, len(targets) if isinstance(targets, list) else 1))
        return original(model, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ace_plug.dormancy, "soft_reset", spy)
        out = module.main(total_steps=400, random_steps=200, causal_interval=200, reset_interval=100,
                          reset_start=100, batch_size=32, hidden=32)
    assert out["updates"] == 200  # one per step after the random ones
    assert [e.update for e in out["resets"]] == [100, 200]
    assert all(e.reset and e.eta == min(e.dormancy, 0.8) for e in out["resets"])
    # each reset blends the actor and both twin critics, each critic with its own target
    assert calls == [("Actor", 0), ("QNet", 1), ("QNet", 1)] * 2
    # fits at 200 and 400 steps; the known effects (2.0, 0.5, 0) rank the weights, which sum to dim A
    w = out["weights"]
    assert out["fits"] == 2 and abs(float(w.sum()) - 3.0) < 1e-4
    assert int(np.argmax(w)) == 0 and int(np.argmin(w)) == 2
    assert out["summary"] == "0 of 2 fits gave uniform weights (0 skipped)"
