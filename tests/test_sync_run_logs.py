"""benchmarks/sync_run_logs.py copies a study's logs, and nothing that must not be committed."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _module():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("sync_run_logs", ROOT / "benchmarks" / "sync_run_logs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_only_the_logs_are_copied_to_the_same_places(tmp_path: Path) -> None:
    sync = _module().sync
    run = tmp_path / "study" / "HalfCheetah-v5" / "sac" / "seed_3"
    (run / "tb").mkdir(parents=True)
    for name, text in {"eval.csv": "step\n1\n", "train.csv": "step\n1\n", "config.json": "{}", "fits.csv": "s\n",
                       "checkpoint.pt": "binary", "study_stdout.log": "log", "tb/events": "x"}.items():
        (run / name).write_text(text)
    (tmp_path / "study" / "driver.log").write_text("not a run")
    copied = sync(tmp_path / "study", tmp_path / "repo")
    rel = sorted(str(p.relative_to(tmp_path / "repo")) for p in copied)
    assert rel == [f"HalfCheetah-v5/sac/seed_3/{n}" for n in ("config.json", "eval.csv", "fits.csv", "train.csv")]
    assert (tmp_path / "repo" / "HalfCheetah-v5/sac/seed_3/eval.csv").read_text() == "step\n1\n"
    assert not (tmp_path / "repo" / "HalfCheetah-v5/sac/seed_3/checkpoint.pt").exists()
    with pytest.raises(FileNotFoundError, match="no study folder"):
        sync(tmp_path / "missing", tmp_path / "repo")


def test_old_logged_keys_are_renamed_and_a_doubled_number_dropped(tmp_path: Path) -> None:
    rename_keys = _module().rename_keys
    f = tmp_path / "train.csv"
    f.write_bytes(b"step,dorm,resets,reset_eta,causal_fits,causal/fits,q_mean\r\n1000,0.5,1,0.2,3,3,7.0\r\n")
    assert rename_keys(f)
    assert f.read_bytes() == b"step,dormancy,reset/count,reset/eta,causal/fits,q_mean\r\n1000,0.5,1,0.2,3,7.0\r\n"
    assert not rename_keys(f)  # already today's names: untouched
