"""Stopping a study on Ray (integrations/study/ray.py, ``run_ray``): a SIGTERM of the driver
cancels its Ray tasks, each task SIGTERMs its agent, the agent checkpoints at the step it is
at, the driver exits 143, and the same command resumes. A file of its own so that pytest-xdist
(``--dist loadfile``) runs it beside tests/test_study.py's Ray tests."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from integrations import study as S
from integrations.common.checkpoint import load_checkpoint
from integrations.common.runlog import read_csv
from tests.test_study import TINY

pytestmark = pytest.mark.slow


def _installed_stopper() -> S.DriverStop | None:
    """The DriverStop whose handler is SIGTERM's now (None: not installed)."""
    handler = signal.getsignal(signal.SIGTERM)
    owner = getattr(handler, "__self__", None)
    return owner if isinstance(owner, S.DriverStop) else None


def test_sigterm_to_the_ray_driver_checkpoints_its_agents_and_the_rerun_resumes(tmp_path: Path,
                                                                                 ray_session: object) -> None:
    flags = list(TINY)
    flags[flags.index("--checkpoint-every") + 1] = "100000"  # no periodic checkpoint: only the SIGTERM's
    # 3,000 steps: long enough that the signal lands mid-run on a fast machine (400 did not)
    # evaluations and causal fits every 1,000 steps, not TINY's 100: most of what the resumed run
    # does is the steps after the signal, and nothing here reads them
    flags[flags.index("--causal-interval") + 1] = "1000"
    argv = ["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--total-steps", "3000", "--eval-every", "1000",
            "--log-every", "50", "--out", str(tmp_path), "--backend", "ray", *flags]
    run_dir = tmp_path / "Pendulum-v1" / "sac" / "seed_0"
    seen: list[int] = []
    problems: list[str] = []

    def stop_when_training() -> None:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            rows = read_csv(run_dir / "train.csv") if (run_dir / "train.csv").is_file() else []
            if rows and _installed_stopper() is not None:  # never signal a process without the handler
                seen.append(int(rows[-1]["step"]))
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.2)
        problems.append("the agent did not start training (or the driver installed no handler)")

    thread = threading.Thread(target=stop_when_training, daemon=True)
    thread.start()
    try:
        with pytest.raises(SystemExit) as stopped:
            S.main(argv)
    finally:
        thread.join(timeout=200)
    assert not problems, problems
    assert stopped.value.code == 143
    assert _installed_stopper() is None  # the driver's handlers are restored
    step = int(load_checkpoint(run_dir / "checkpoint.pt", require=("step",))["step"])
    assert seen and seen[0] <= step < 3000  # checkpointed where it was, not at a periodic step or the end
    log = (run_dir / "study_stdout.log").read_text()
    assert f"SIGTERM: stopped after a checkpoint at step {step} " in log
    assert not (run_dir / S.DONE).exists() and not (run_dir / "study_agent.pid").exists()
    before = read_csv(run_dir / "train.csv")

    assert S.main(argv) == 0  # the same command: the run resumes from that checkpoint and finishes
    after = read_csv(run_dir / "train.csv")
    assert after[:len(before)] == before and after[-1]["step"] == 3000
    assert (run_dir / S.DONE).exists()
    assert (run_dir / "study_stdout.log").read_text().count("\n$ ") == 2
