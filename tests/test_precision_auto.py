"""``--precision auto`` (issue 41): bf16 where the device has fast bfloat16 and the update is
wide enough to pay, fp32 otherwise; resolved once before the agent is built, said at start,
recorded in ``config.json``'s ``"resolved"``, compared by its choice on ``--resume``. And the
explicit ``--precision bf16`` warning: only on a CPU without AVX512-BF16 and without AMX.

The CPU's capabilities are monkeypatched (:func:`integrations.common.precision.cpu_bf16_support`),
so these tests do not depend on the machine that runs them.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common import precision as prec
from integrations.common.checkpoint import load_checkpoint
from integrations.common.config import parse_config
from integrations.common.precision import (
    AUTO_BF16_GEMM,
    PRECISION_CHOICES,
    PRECISIONS,
    check_precision,
    choose_precision,
    precision_of,
)
from integrations.common.runtime.resume import resume_config_differences
from integrations.cql_ace import CQLConfig
from integrations.cql_ace import train as train_cql
from integrations.sac_ace import SACAgent, SACConfig, train
from integrations.td3_ace import TD3Config

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CPU = torch.device("cpu")
SPACE = gym.spaces.Box(np.array([-2.0, -1.0], np.float32), np.array([2.0, 1.0], np.float32))
EPYC = {"capability": "AVX512", "amx_bf16": False, "avx512_bf16": True}  # the measured CPU: AVX512-BF16, no AMX
SAPPHIRE = {"capability": "AVX512", "amx_bf16": True, "avx512_bf16": True}
AVX2 = {"capability": "AVX2", "amx_bf16": False, "avx512_bf16": False}


def _cpu(monkeypatch: pytest.MonkeyPatch, support: dict[str, Any]) -> None:
    """Make this CPU look like ``support`` to every probe (auto's choice and check_precision's warning)."""
    monkeypatch.setattr(prec, "cpu_bf16_support", lambda: dict(support))
    monkeypatch.setattr(prec, "cpu_model", lambda: "Test CPU")
    monkeypatch.setattr(prec, "_WARNED", set())


@pytest.fixture(autouse=True)
def _quiet_bf16_warning() -> Iterator[None]:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="--precision bf16", category=RuntimeWarning)
        yield


# ------------------------------------------------------------------------------- the rule
def test_auto_picks_bf16_for_the_papers_512_wide_networks_on_a_fast_bf16_cpu(monkeypatch):
    _cpu(monkeypatch, EPYC)
    choice = precision_of(SACConfig(device="cpu", precision="auto"))  # 512x2, batch 512
    assert (choice.precision, choice.auto) == ("bf16", True)
    assert choice.line() == ("precision: bf16 (auto: AVX512-BF16 CPU, networks 512 wide, batch 512: bf16 matmuls "
                             "measured 4.38x fp32 at 512^3 (a 512-wide layer, batch 512))")
    assert choice.record() == {"precision": "bf16", "precision_why": choice.why}
    _cpu(monkeypatch, SAPPHIRE)
    assert precision_of(SACConfig(device="cpu", precision="auto")).why.startswith("AMX CPU")


def test_auto_keeps_fp32_for_a_single_64x2_network_and_takes_bf16_for_a_population_of_them(monkeypatch):
    _cpu(monkeypatch, EPYC)
    small = dict(device="cpu", precision="auto", hidden=64, batch_size=128)
    one = precision_of(SACConfig(**small))
    assert one.precision == "fp32" and "0.71x fp32" in one.why and "networks 64 wide, batch 128" in one.why
    assert precision_of(SACConfig(**small, population=8)).precision == "fp32"  # 2**22: not measured to pay
    sixteen = precision_of(SACConfig(**small, population=16))  # the measured bmm: 3.13x
    assert sixteen.precision == "bf16" and "population 16" in sixteen.why and "3.13x" in sixteen.why
    assert 16 * 128 * 64 * 64 == AUTO_BF16_GEMM
    assert precision_of(SACConfig(device="cpu", precision="auto", hidden=256, batch_size=128)).precision == "bf16"
    assert precision_of(SACConfig(device="cpu", precision="auto", hidden=128, batch_size=128)).precision == "fp32"
    assert precision_of(SACConfig(device="cpu", precision="auto", layers=0)).precision == "fp32"  # linear: no size


def test_auto_keeps_fp32_on_a_cpu_without_fast_bf16_and_says_why(monkeypatch):
    _cpu(monkeypatch, AVX2)
    choice = precision_of(SACConfig(device="cpu", precision="auto"))
    assert choice.precision == "fp32"
    assert choice.why == ("this CPU (Test CPU, torch capability AVX2) has neither AVX512-BF16 nor AMX: bfloat16 "
                          "matmuls are emulated there and slower than fp32")


def test_auto_on_other_devices_and_explicit_precisions(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    gpu = choose_precision("auto", device="cuda", width=512, batch=512)
    assert gpu.precision == "bf16" and "not measured" in gpu.why
    assert choose_precision("auto", device="cuda", width=64, batch=128).precision == "fp32"
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: False)
    assert choose_precision("auto", device="cuda", width=512, batch=512).precision == "fp32"
    assert choose_precision("auto", device="mps", width=512, batch=512).precision == "fp32"
    assert choose_precision("auto", width=None, batch=512, cpu=EPYC).precision == "fp32"
    for given in PRECISIONS:  # taken as they are, nothing to say or record
        choice = choose_precision(given, width=512, batch=512)
        assert (choice.precision, choice.auto, choice.record()) == (given, False, {})
    with pytest.raises(ValueError, match="precision must be one of"):
        choose_precision("fp16")


def test_the_command_line_takes_auto_and_every_agent_config_does(capsys):
    assert PRECISION_CHOICES == ("fp32", "bf16", "fp64", "auto") and PRECISIONS == ("fp32", "bf16", "fp64")
    assert parse_config(SACConfig, ["--precision", "auto"]).precision == "auto"
    assert SACConfig().precision == "fp32"  # auto is opt-in
    for cls in (SACConfig, TD3Config, CQLConfig):
        assert cls(precision="auto").precision == "auto"
    with pytest.raises(SystemExit):
        parse_config(SACConfig, ["--precision", "fp16"])
    assert "'auto'" in capsys.readouterr().err


def test_an_agent_never_runs_in_auto_itself():
    with pytest.raises(ValueError, match="--precision auto is resolved before the agent is built"):
        SACAgent(3, SPACE, SACConfig(hidden=16, batch_size=16, device="cpu", precision="auto"), CPU)
    with pytest.raises(ValueError, match="resolved before"):
        check_precision("auto", CPU)


# -------------------------------------------------------------- the bf16 warning, honestly
@pytest.mark.parametrize(("support", "warns"), [(AVX2, True), (EPYC, False), (SAPPHIRE, False)])
def test_explicit_bf16_warns_once_only_on_a_cpu_without_avx512_bf16_or_amx(monkeypatch, support, warns):
    _cpu(monkeypatch, support)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_precision("bf16", CPU)
        check_precision("bf16", CPU)
        check_precision("fp32", CPU)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(msgs) == (1 if warns else 0)
    if warns:
        assert "Test CPU" in msgs[0] and "neither AMX" in msgs[0] and "slower than in fp32" in msgs[0]


# ------------------------------------------------------------------- a run with auto
def _tiny(tmp_path: Path, **kw: Any) -> SACConfig:
    # 256 wide at batch 128: 2**23 multiply-adds per product, the smallest size auto takes bf16 for
    base = dict(env="Pendulum-v1", device="cpu", progress=False, precision="auto", hidden=256, batch_size=128,
                total_steps=40, learning_starts=30, buffer_size=200, causal_sample_size=30, causal_interval=30,
                eval_every=40, eval_episodes=1, max_episode_steps=20, checkpoint_every=40, log_every=20, threads=1,
                causal_method="reward-ols", out=str(tmp_path / "run"))
    return SACConfig(**(base | kw))


def test_an_auto_run_builds_its_agent_in_the_choice_says_it_once_and_records_it(tmp_path, monkeypatch, capsys):
    _cpu(monkeypatch, EPYC)
    summary = train(_tiny(tmp_path))
    err = capsys.readouterr().err
    assert err.count("precision: bf16 (auto: AVX512-BF16 CPU, networks 256 wide, batch 128:") == 1
    agent = summary["agent"]
    assert agent.cfg.precision == "bf16"
    assert all(v.startswith("closed form, bf16 matmuls") for k, v in agent.plan.record().items() if k != "act")
    config = json.loads((Path(summary["out"]) / "config.json").read_text())
    assert config["precision"] == "auto"
    assert config["resolved"]["precision"] == "bf16"
    assert config["resolved"]["precision_why"].startswith("AVX512-BF16 CPU, networks 256 wide")
    assert "bf16 matmuls" in config["resolved"]["gradients"]["critic"]
    state = load_checkpoint(Path(summary["out"]) / "checkpoint.pt")
    assert state["config"]["precision"] == "auto" and state["resolved"]["precision"] == "bf16"


def test_an_auto_run_of_a_small_network_trains_in_fp32(tmp_path, monkeypatch, capsys):
    _cpu(monkeypatch, EPYC)
    summary = train(_tiny(tmp_path, hidden=16, batch_size=16, total_steps=35))
    assert "precision: fp32 (auto: AVX512-BF16 CPU, but networks 16 wide" in capsys.readouterr().err
    assert summary["agent"].cfg.precision == "fp32"
    assert not any("bf16" in v for v in summary["agent"].plan.record().values())
    assert json.loads((Path(summary["out"]) / "config.json").read_text())["resolved"]["precision"] == "fp32"


def test_a_resumed_auto_run_resumes_and_is_refused_where_auto_would_switch(tmp_path, monkeypatch, capsys):
    _cpu(monkeypatch, EPYC)
    cfg = _tiny(tmp_path)
    train(cfg)
    resumed = train(dataclasses.replace(cfg, resume=True, total_steps=45))
    assert resumed["step"] == 45 and resumed["agent"].cfg.precision == "bf16"
    assert "resuming" in capsys.readouterr().out
    _cpu(monkeypatch, AVX2)  # the same run resumed on a CPU where auto picks fp32: it would switch precision
    with pytest.raises(ValueError, match=r"precision: 'auto -> bf16' in the checkpoint, 'auto -> fp32' now"):
        train(dataclasses.replace(cfg, resume=True, total_steps=50))
    explicit = train(dataclasses.replace(cfg, resume=True, total_steps=48, precision="bf16"))  # what auto chose
    assert explicit["step"] == 48 and explicit["agent"].cfg.precision == "bf16"


def test_resume_compares_precision_by_what_auto_resolved_to(monkeypatch):
    _cpu(monkeypatch, EPYC)
    wide, small = SACConfig(device="cpu", precision="auto"), SACConfig(device="cpu", precision="auto", hidden=64)
    saved = dataclasses.asdict(wide)
    assert resume_config_differences(saved, wide, {"precision": "bf16"}) == {}
    assert resume_config_differences(saved, dataclasses.replace(wide, precision="bf16"), {"precision": "bf16"}) == {}
    assert resume_config_differences(dataclasses.asdict(dataclasses.replace(wide, precision="bf16")), wide) == {}
    assert resume_config_differences(saved, dataclasses.replace(wide, precision="fp32"), {"precision": "bf16"}) == {
        "precision": ("auto -> bf16", "fp32")}
    assert resume_config_differences(saved, wide) == {}  # no recorded choice: auto equals auto
    diffs = resume_config_differences(dataclasses.asdict(small) | {"hidden": 512}, small, {"precision": "bf16"})
    assert diffs["precision"] == ("auto -> bf16", "auto -> fp32") and "hidden" in diffs


def test_a_population_resolves_auto_once_for_all_its_members(tmp_path, monkeypatch, capsys):
    _cpu(monkeypatch, EPYC)
    # 256 wide at batch 64, P = 2: 2**23 multiply-adds per batched product
    summary = train(_tiny(tmp_path, batch_size=64, population=2, total_steps=35))
    assert capsys.readouterr().err.count("precision: bf16 (auto:") == 1
    pop = summary["population"]
    assert pop.fused.cfg.precision == "bf16" and all(m.cfg.precision == "bf16" for m in pop.members)
    for member in summary["members"]:
        config = json.loads((Path(member["out"]) / "config.json").read_text())
        assert config["precision"] == "auto" and config["resolved"]["precision"] == "bf16"
        assert "population 2" in config["resolved"]["precision_why"]


def test_an_offline_auto_run_records_its_choice(tmp_path, monkeypatch, capsys, pendulum_dataset):
    _cpu(monkeypatch, AVX2)
    cfg = CQLConfig(env=str(pendulum_dataset), algo="cql-ace", total_steps=4, hidden=16, layers=2, batch_size=16,
                    eval_every=4, eval_episodes=1, checkpoint_every=4, log_every=2, out=str(tmp_path / "cql"),
                    progress=False, device="cpu", precision="auto", causal_sample_size=300)
    summary = train_cql(cfg)
    assert "precision: fp32 (auto: this CPU (Test CPU, torch capability AVX2) has neither" in capsys.readouterr().err
    assert summary["agent"].cfg.precision == "fp32"
    config = json.loads((tmp_path / "cql" / "config.json").read_text())
    assert config["precision"] == "auto" and config["resolved"]["precision"] == "fp32"
    again = train_cql(dataclasses.replace(cfg, resume=True, total_steps=6))
    assert again["step"] == 6
    assert load_checkpoint(tmp_path / "cql" / "checkpoint.pt")["resolved"]["precision"] == "fp32"
