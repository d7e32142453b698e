"""Weights & Biases logging (``--wandb``, :class:`integrations.common.runlog.WandbSink`).

The end-to-end test trains a tiny sac_ace run offline (no network), reads the scalars back
from W&B's own ``.wandb`` transaction log and compares them with the CSV files step for
step, then resumes the run and checks the W&B run continues (same id, later steps only).
The others swap the ``wandb`` module for a fake one, so they are fast and need no service.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import sys
import time
import types
from pathlib import Path
from typing import Any

import pytest

from integrations.common.loop import RESUME_MAY_DIFFER, resume_config_differences
from integrations.common.runlog import (
    WANDB_ID_FILE,
    RunLogger,
    WandbOptions,
    read_csv,
    resolve_wandb_mode,
    wandb_names,
    wandb_options,
)

# ------------------------------------------------------------------ reading a .wandb file


def read_wandb_records(path: Path) -> list[Any]:
    """The ``Record`` protos of a ``.wandb`` file.

    The file is W&B's transaction log in LevelDB's log format (wandb-core's ``leveldb``
    writer: a 7-byte header ``:W&B`` + ident + version, then 32 KiB blocks of chunks, each
    ``crc32 (4) | length (2, little endian) | type (1: full, 2: first, 3: middle, 4: last)``);
    wandb 0.31 has no Python reader any more (``wandb.sdk.internal.datastore`` is gone).
    """
    from wandb.proto import wandb_internal_pb2 as pb

    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:7]
    block, pos, pending, records = 32 * 1024, 7, b"", []
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # the block's tail is padding
            pos += block - pos % block
            continue
        _, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        chunk, pos = data[pos + 7:pos + 7 + length], pos + 7 + length
        if kind == 0:
            continue
        pending = chunk if kind in (1, 2) else pending + chunk
        if kind in (1, 4):
            record = pb.Record()
            record.ParseFromString(pending)
            records.append(record)
    return records


def finished_records(path: Path, timeout: float = 20.0) -> list[Any]:
    """:func:`read_wandb_records` once the file holds the run's ``exit`` record: wandb-core
    writes the file in the background and may not have flushed it when ``run.finish`` returns."""
    deadline = time.monotonic() + timeout
    while True:
        records = read_wandb_records(path)
        if any(r.WhichOneof("record_type") == "exit" for r in records) or time.monotonic() > deadline:
            return records
        time.sleep(0.1)


def wandb_history(path: Path) -> tuple[Any, dict[int, dict[str, float]]]:
    """The run record and ``{step: {key: value}}`` of the history rows of a ``.wandb`` file."""
    run, rows = None, {}
    for record in finished_records(path):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            run = record.run
        elif kind == "history":
            items = {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in record.history.item}
            rows.setdefault(int(record.history.step.num), {}).update(
                {k: float(v) for k, v in items.items() if not k.startswith("_")})
    return run, rows


def csv_scalars(out: Path) -> dict[int, dict[str, float]]:
    """``{step: {f"{stream}/{column}": value}}`` of every CSV of a run, NaN values left out."""
    rows: dict[int, dict[str, float]] = {}
    for path in sorted(out.glob("*.csv")):
        for row in read_csv(path):
            rows.setdefault(int(row["step"]), {}).update(
                {f"{path.stem}/{k}": v for k, v in row.items() if k != "step" and math.isfinite(v)})
    return rows


# ------------------------------------------------------------------------- end to end


_TINY = ["--env", "Pendulum-v1", "--learning-starts", "25", "--eval-every", "50", "--eval-episodes", "1",
         "--max-episode-steps", "40", "--log-every", "25", "--checkpoint-every", "50", "--causal-sample-size", "20",
         "--causal-interval", "25",
         "--hidden", "16", "--batch-size", "16", "--buffer-size", "1000", "--no-progress", "--device", "cpu",
         "--threads", "1", "--wandb", "--wandb-mode", "offline"]


@pytest.fixture
def wandb_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """W&B's folders in ``tmp_path``, no network, no key; the service shut down after."""
    wandb = pytest.importorskip("wandb")
    for name, sub in (("WANDB_DIR", "wb"), ("WANDB_CONFIG_DIR", "wb_config"), ("WANDB_CACHE_DIR", "wb_cache"),
                      ("WANDB_DATA_DIR", "wb_data"), ("WANDB_ARTIFACT_DIR", "wb_artifacts")):
        (tmp_path / sub).mkdir()
        monkeypatch.setenv(name, str(tmp_path / sub))
    for name in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_RUN_ID", "WANDB_RESUME", "WANDB_PROJECT"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DISABLE_GIT", "true")
    monkeypatch.setenv("WANDB__DISABLE_STATS", "true")
    yield wandb
    wandb.teardown()


@pytest.mark.slow
def test_offline_run_holds_the_csv_scalars_and_resume_continues_it(tmp_path: Path, wandb_env: Any) -> None:
    from integrations import sac_ace

    out = tmp_path / "mystudy" / "Pendulum-v1" / "ace" / "seed_0"
    sac_ace.main([*_TINY, "--total-steps", "100", "--out", str(out)])
    runs = sorted((out / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 1
    run, history = wandb_history(runs[0])
    expected = csv_scalars(out)
    # episodes every 40, train (once updates run) every 25, causal fits (fits.csv) every 25 from step 20
    assert set(expected) == {20, 40, 45, 50, 70, 75, 80, 95, 100}
    assert {"fits/w_0", "fits/uniform"} <= set(expected[20])
    assert {"train/critic_loss", "eval/return_mean"} <= set(expected[100]) and "episodes/return" in expected[80]
    assert history == expected  # every scalar, step for step, bit for bit (JSON floats round-trip)
    assert (run.project, run.run_group, run.display_name) == ("mystudy", "Pendulum-v1/ace", "seed_0")
    config = {item.key: json.loads(item.value_json) for item in run.config.update}
    saved = json.loads((out / "config.json").read_text())
    assert {k: config[k] for k in saved} == saved
    run_id = json.loads((out / WANDB_ID_FILE).read_text())["id"]
    assert run.run_id == run_id

    # resumed (with other logging flags, which resuming allows): the same W&B run goes on
    sac_ace.main([*_TINY, "--total-steps", "130", "--log-every", "30", "--out", str(out), "--resume"])
    runs = sorted((out / "wandb").glob("offline-run-*/run-*.wandb"))
    assert len(runs) == 2
    resumed, tail = wandb_history(runs[1])  # offline-run-<time>-<id>: the later one
    assert resumed.run_id == run_id
    expected = csv_scalars(out)
    assert sorted(tail) == [120, 130]  # only the steps after the checkpoint (an episode at 120, train and eval)
    assert tail == {s: expected[s] for s in expected if s > 100}
    assert history == {s: expected[s] for s in expected if s <= 100}


# --------------------------------------------------------------- without the real service


class _FakeRun:
    def __init__(self, fail_log: bool = False, starting_step: int = 0) -> None:
        self.id, self.project, self.starting_step = "fake01", "p", starting_step
        self.fail_log, self.logged, self.finished = fail_log, [], []

    def log(self, values: dict[str, float], step: int) -> None:
        if self.fail_log:
            raise ConnectionError("network down")
        self.logged.append((step, values))

    def finish(self, exit_code: int = 0) -> None:
        self.finished.append(exit_code)


def _fake_wandb(monkeypatch: pytest.MonkeyPatch, run: _FakeRun | None, calls: list[dict[str, Any]]) -> None:
    def init(**kwargs: Any) -> _FakeRun:
        calls.append(kwargs)
        if run is None:
            raise TimeoutError("wandb.init timed out")
        return run

    module = types.SimpleNamespace(init=init, Settings=lambda **kw: kw)
    monkeypatch.setitem(sys.modules, "wandb", module)


def test_missing_wandb_is_a_clear_error_at_start(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from integrations import sac_ace

    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError
    with pytest.raises(ImportError, match=r"--wandb needs the wandb package.*pip install 'ace-plug\[wandb\]'"):
        sac_ace.main([*_TINY, "--total-steps", "30", "--out", str(tmp_path / "run")])
    assert not (tmp_path / "run" / "train.csv").exists()  # refused before any step
    RunLogger(tmp_path / "plain", tensorboard=False).close()  # without --wandb nothing imports it


def test_values_init_failure_log_failure_and_exit_code(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    opts = WandbOptions(mode="offline", config={"seed": 1})
    calls: list[dict[str, Any]] = []
    run = _FakeRun()
    _fake_wandb(monkeypatch, run, calls)
    log = RunLogger(tmp_path / "a", tensorboard=False, wandb=opts)
    log.log("train", 10, {"loss": 0.5, "bad": float("nan"), "n": 3})
    try:
        raise SystemExit(143)  # the loop's SIGTERM stop closes its logger while this propagates
    except SystemExit:
        log.close()
    assert run.logged == [(10, {"train/loss": 0.5, "train/n": 3.0})]  # NaN skipped, as TensorBoard does
    assert run.finished == [143]
    assert calls[0]["mode"] == "offline" and calls[0]["resume"] == "allow" and calls[0]["config"] == {"seed": 1}
    assert calls[0]["dir"] == str(tmp_path / "a") and calls[0]["id"] is None
    assert json.loads((tmp_path / "a" / WANDB_ID_FILE).read_text())["id"] == "fake01"

    # resuming reuses the id and sends no step the W&B run already has (it is at step 19)
    calls.clear()
    run = _FakeRun(starting_step=20)
    _fake_wandb(monkeypatch, run, calls)
    log = RunLogger(tmp_path / "a", resume_step=10, tensorboard=False, wandb=opts)
    for step in (15, 19, 20):
        log.log("train", step, {"loss": float(step)})
    log.close()
    assert calls[0]["id"] == "fake01" and [s for s, _ in run.logged] == [20] and run.finished == [0]
    assert [r["step"] for r in read_csv(tmp_path / "a" / "train.csv")] == [10, 15, 19, 20]

    # killed at step 30 after a checkpoint at 20 (no finish), resumed offline (no starting_step):
    # the file's last step sent keeps 25 and 30 from being sent twice
    run = _FakeRun()
    _fake_wandb(monkeypatch, run, calls)
    log = RunLogger(tmp_path / "k", tensorboard=False, wandb=opts)
    for step in (10, 20, 30):
        log.log("train", step, {"loss": float(step)})
    assert json.loads((tmp_path / "k" / WANDB_ID_FILE).read_text())["last_step"] == 30
    run = _FakeRun()
    _fake_wandb(monkeypatch, run, calls)
    log = RunLogger(tmp_path / "k", resume_step=20, tensorboard=False, wandb=opts)
    for step in (25, 30, 35):
        log.log("train", step, {"loss": float(step)})
    log.close()
    assert [s for s, _ in run.logged] == [35]
    assert [r["step"] for r in read_csv(tmp_path / "k" / "train.csv")] == [10, 20, 25, 30, 35]

    # init fails: a warning, the CSV goes on
    _fake_wandb(monkeypatch, None, calls)
    log = RunLogger(tmp_path / "b", tensorboard=False, wandb=opts)
    log.log("train", 1, {"loss": 1.0})
    log.close()
    assert "wandb.init failed (TimeoutError: wandb.init timed out)" in capsys.readouterr().err
    assert read_csv(tmp_path / "b" / "train.csv") == [{"step": 1.0, "loss": 1.0}]

    # log fails mid-run: a warning once, the run finished as failed, the CSV goes on
    run = _FakeRun(fail_log=True)
    _fake_wandb(monkeypatch, run, calls)
    log = RunLogger(tmp_path / "c", tensorboard=False, wandb=opts)
    for step in (1, 2):
        log.log("train", step, {"loss": float(step)})
    log.close()
    err = capsys.readouterr().err
    assert err.count("run.log failed at step 1 (ConnectionError: network down)") == 1 and "step 2" not in err
    assert run.finished == [1] and len(read_csv(tmp_path / "c" / "train.csv")) == 2


def test_mode_default(tmp_path: Path) -> None:
    assert resolve_wandb_mode("auto", {"WANDB_MODE": "disabled", "WANDB_API_KEY": "k" * 40}) == ("disabled", None)
    assert resolve_wandb_mode("auto", {"WANDB_API_KEY": "k" * 40}) == ("online", None)
    assert resolve_wandb_mode("online", {}) == ("online", None)
    no_key = {"NETRC": str(tmp_path / "absent")}
    mode, info = resolve_wandb_mode("auto", no_key)
    assert mode == "offline" and "wandb sync" in info
    netrc = tmp_path / "netrc"
    netrc.write_text("machine api.wandb.ai\n  login user\n  password " + "k" * 40 + "\n")
    assert resolve_wandb_mode("auto", {"NETRC": str(netrc)}) == ("online", None)  # `wandb login` stores it there
    assert resolve_wandb_mode("auto", {"NETRC": str(netrc), "WANDB_BASE_URL": "https://wandb.example.org"})[0] == "offline"
    with pytest.raises(ValueError, match="got 'onlin'"):
        resolve_wandb_mode("onlin", {})


def test_names_options_and_resume_with_other_wandb_flags() -> None:
    from integrations.sac_ace import SACConfig

    assert wandb_names("/x/paper/Hopper-v5/sac/seed_12") == ("paper", "Hopper-v5/sac", "seed_12")
    assert wandb_names("/x/runs/ace") == ("ace-plug", None, "ace")
    assert wandb_options(SACConfig()) is None
    cfg = SACConfig(wandb=True, wandb_project="proj", wandb_mode="offline", seed=4)
    opts = wandb_options(cfg)
    assert opts is not None and (opts.project, opts.mode, opts.config["seed"]) == ("proj", "offline", 4)
    with pytest.raises(ValueError, match="wandb_mode"):
        SACConfig(wandb_mode="onlin")
    assert {"wandb", "wandb_project", "wandb_mode"} <= RESUME_MAY_DIFFER
    saved = dataclasses.asdict(SACConfig(seed=4))
    saved = {k: v for k, v in saved.items() if not k.startswith("wandb")}  # a checkpoint from before the flags
    assert resume_config_differences(saved, cfg) == {}


def test_cql_logs_the_same_scalars(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The offline loop (CQL) sends its CSV rows too, and finishes the run."""
    from integrations.cql_ace import CQLConfig, train
    from integrations.make_dataset import MakeDatasetConfig, make_dataset

    data = tmp_path / "data.npz"
    make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=200, seed=1, minari_id="none",
                                   d4rl_path=str(data), ref_min=-1500.0, ref_max=-150.0, progress=False))
    run, calls = _FakeRun(), []
    _fake_wandb(monkeypatch, run, calls)
    cfg = CQLConfig(env=str(data), algo="cql", total_steps=20, hidden=8, layers=2, batch_size=8, eval_every=20,
                    eval_episodes=1, checkpoint_every=20, log_every=10, out=str(tmp_path / "run"), progress=False,
                    device="cpu", wandb=True, wandb_mode="offline")
    train(cfg)
    sent: dict[int, dict[str, float]] = {}
    for step, values in run.logged:
        sent.setdefault(step, {}).update(values)
    assert sent == csv_scalars(tmp_path / "run") and set(sent) == {10, 20}
    assert "eval/normalized_score" in sent[20] and run.finished == [0]
    assert calls[0]["config"]["algo"] == "cql" and calls[0]["name"] == "run" and calls[0]["project"] == "ace-plug"
