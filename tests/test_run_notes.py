"""Runs that cannot do what was asked say so (issue 32): before the first step (no update, no
causal fit or no soft reset can happen within ``--total-steps``) and at the end (with the
true reason); the last partial logging interval reaches ``train.csv``, and every causal fit
and soft reset is logged at the step it happened (``fits.csv``, ``resets.csv``)."""

from __future__ import annotations

import contextlib
import dataclasses
import io
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common.loop import first_reset_update, schedule_notes
from integrations.common.runlog import read_csv
from integrations.sac_ace import SACAgent, SACConfig, main

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = ["--hidden", "16", "--batch-size", "16", "--eval-episodes", "1", "--no-progress", "--threads", "1"]


def _run(tmp_path: Path, *flags: str) -> tuple[str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        main(["--env", "Pendulum-v1", "--out", str(tmp_path / "run"), *TINY, *flags])
    return out.getvalue(), err.getvalue()


def test_a_run_too_short_for_anything_says_so_at_start_and_at_the_end(tmp_path: Path) -> None:
    out, err = _run(tmp_path, "--total-steps", "300")  # defaults: learning starts at 5,000, N_c = 10,000
    assert "note: no gradient update can happen: updates start after step 5000" in err
    assert "note: no causal fit can happen: the first needs 10000 transitions" in err
    assert "note: no soft reset can happen: the first is due at policy update 200000" in err
    assert "no gradient update was made: updates start after step 5000, the run ended at step 300" in out
    assert "no soft reset happened: the first is due at policy update 200000, the run made 0" in out
    # the true reason: no fit ran at all (not "no fit found an effect")
    assert "no causal fit ran (D_c held 300 of the 10000 transitions a fit needs)" in out
    assert "no fit found an effect" not in out


def test_a_run_that_fits_and_resets_gives_no_notes_and_logs_its_last_partial_interval(tmp_path: Path) -> None:
    out, err = _run(tmp_path, "--total-steps", "250", "--learning-starts", "50", "--causal-sample-size", "100",
                    "--causal-interval", "100", "--reset-interval", "60", "--reset-start", "60",
                    "--log-every", "70", "--eval-every", "250")
    assert "note:" not in err
    assert "no soft reset happened" not in out and "no gradient update was made" not in out
    steps = [int(row["step"]) for row in read_csv(tmp_path / "run" / "train.csv")]
    assert steps == [70, 140, 210, 250]  # 250 is the last, partial interval
    train = read_csv(tmp_path / "run" / "train.csv")
    assert train[-1]["reset/count"] == 3  # policy updates 60, 120, 180 of 200
    # each event at its true step, not at the train.csv row after it
    resets = read_csv(tmp_path / "run" / "resets.csv")
    assert [(r["step"], r["update"]) for r in resets] == [(110, 60), (170, 120), (230, 180)]  # updates from step 51
    assert all(0.0 <= r["eta"] <= 0.8 for r in resets)
    fits = read_csv(tmp_path / "run" / "fits.csv")
    assert [r["data_step"] for r in fits] == [100, 200] and set(fits[0]) >= {"step", "uniform", "w_0"}
    # extended with --resume: the old end's partial row goes, the log reads as one run of 300 steps
    _run(tmp_path, "--total-steps", "300", "--learning-starts", "50", "--causal-sample-size", "100",
         "--causal-interval", "100", "--reset-interval", "60", "--reset-start", "60",
         "--log-every", "70", "--eval-every", "250", "--resume")
    assert [int(row["step"]) for row in read_csv(tmp_path / "run" / "train.csv")] == [70, 140, 210, 280, 300]


def test_resuming_with_another_log_interval_keeps_the_last_regular_row(tmp_path: Path) -> None:
    """The previous run's interval decides what was partial: its row at 100 (a multiple of
    its --log-every 25) stays when the resumed run logs every 30."""
    flags = ["--learning-starts", "50", "--eval-every", "100"]
    _run(tmp_path, "--total-steps", "100", "--log-every", "25", *flags)
    _run(tmp_path, "--total-steps", "130", "--log-every", "30", "--resume", *flags)
    assert [int(row["step"]) for row in read_csv(tmp_path / "run" / "train.csv")] == [75, 100, 120, 130]


def test_first_reset_update_and_the_reset_note_follow_the_schedule() -> None:
    assert first_reset_update(50, 0) == 50 and first_reset_update(50, 50) == 50 and first_reset_update(50, 51) == 100
    cfg = SACConfig(env="Pendulum-v1", total_steps=1_000, learning_starts=100, hidden=16, batch_size=16,
                    reset_interval=900, reset_start=0, causal_sample_size=500, device="cpu")
    box = gym.spaces.Box(-np.ones(1, np.float32), np.ones(1, np.float32))
    agent = SACAgent(3, box, cfg, torch.device("cpu"))
    assert schedule_notes(agent, cfg) == []  # 900 updates fit into 1,000 - 100 steps
    late = dataclasses.replace(cfg, reset_interval=901, causal_sample_size=1_001)
    notes = schedule_notes(SACAgent(3, box, late, torch.device("cpu")), late)
    assert len(notes) == 2
    assert notes[0].startswith("no causal fit can happen: the first needs 1001 transitions")
    assert notes[1].startswith("no soft reset can happen: the first is due at policy update 901")
    assert notes[1].endswith("the run makes at most 900")
