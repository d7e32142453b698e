"""Faults a run meets in the wild: signals, bad checkpoint files, a full disk, changed settings.

Each class holds one guarantee (its docstring states it). The fast tests drive the real
loops (:func:`run_off_policy`, :func:`run_offline`) with a small counting agent that sends
itself a signal in the middle of an update, so "the checkpoint holds no half-applied
update" is checked exactly (``started == finished`` updates); the slow ones send signals
to a real ``integrations/sac_ace.py`` process at a random moment and compare the resumed
run, bit for bit, with a run that was not interrupted.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common import checkpoint as checkpoint_module
from integrations.common.buffer import ReplayBuffer
from integrations.common.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from integrations.common.loop import RESUME_MAY_DIFFER, OnlineConfig, run_off_policy
from integrations.common.offline_loop import run_offline
from integrations.common.runlog import read_csv
from integrations.common.runtime import run as run_module
from integrations.common.runtime import signals as signals_module

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ------------------------------------------------------------------------------ helpers
class Walk(gym.Env):
    """A 1-D random walk with 7-step episodes: cheap, seeded, with episode ends."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None):
        super().reset(seed=seed)
        self.t, self.x = 0, float(self.np_random.normal())
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return np.array([self.t / 7.0, self.x], np.float32)

    def step(self, action):
        self.t += 1
        self.x = 0.9 * self.x + float(action[0]) + 0.1 * float(self.np_random.normal())
        return self._obs(), -self.x**2, False, self.t >= 7, {}


class CountingAgent:
    """An agent whose updates are two halves; ``plan`` maps update numbers to signals sent
    to this process between the halves (a half-applied update shows as started > finished)."""

    def __init__(self, plan: dict[int, list[int]] | None = None) -> None:
        self.plan = plan or {}
        self.w = np.zeros(2)
        self.started = self.finished = 0

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        noise = 0.0 if deterministic else 0.3 * np.random.normal()
        return np.array([np.tanh(float(obs @ self.w) + noise)], np.float32)

    def observe(self, *args: Any) -> None:
        pass

    def update(self, buffer: ReplayBuffer) -> dict[str, float]:
        self.started += 1
        batch = buffer.sample(4)
        self.w = self.w + 0.01 * batch.obs.mean(0).numpy() * float(batch.rewards.mean())
        for sig in self.plan.get(self.started, ()):
            os.kill(os.getpid(), sig)  # the handler runs here, in the middle of the update
        self.finished += 1
        return {"w0": float(self.w[0]), "finished": float(self.finished)}

    def progress(self) -> dict[str, float]:
        return {"w0": float(self.w[0])}

    def causal_history(self):
        return [], []

    def state_dict(self) -> dict[str, Any]:
        return {"w": self.w.copy(), "started": self.started, "finished": self.finished}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.w, self.started, self.finished = state["w"].copy(), int(state["started"]), int(state["finished"])


def _cfg(out: Path, **kw) -> OnlineConfig:
    base = OnlineConfig(env="walk", algo="counting", total_steps=40, learning_starts=5, eval_every=1000,
                        eval_episodes=1, checkpoint_every=10, log_every=5, out=str(out), progress=False, seed=0)
    return dataclasses.replace(base, **kw)


def _online(out: Path, plan: dict[int, list[int]] | None = None, **kw) -> tuple[CountingAgent, Any]:
    """Run the online loop; returns the agent and the summary or the exception it ended with."""
    agent = CountingAgent(plan)
    cfg = _cfg(out, **kw)
    try:
        result: Any = run_off_policy(agent, Walk(), Walk(), ReplayBuffer(2, 1, 1000, seed=cfg.seed), cfg)
    except (KeyboardInterrupt, SystemExit) as exc:
        result = exc
    return agent, result


def _rows(path: Path) -> list[dict[str, float | None]]:
    """A log's rows without wall-clock rates, NaN as None (so two NaN cells compare equal)."""
    return [{k: (None if v != v else v) for k, v in r.items() if not k.endswith("per_second")} for r in read_csv(path)]


#: Wall-clock entries of the causal tracker's state (fit durations, messages quoting them).
_WALL_CLOCK = ("seconds", "message")


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Where two states differ, wall-clock entries aside (for failure messages)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(map(str, a))} vs {sorted(map(str, b))}"]
        return [d for k in a if k not in _WALL_CLOCK for d in _differences(a[k], b[k], f"{where}[{k!r}]")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{where}[{i}]")]
    return [] if _same_state(a, b) else [where]


def _same_state(a: Any, b: Any) -> bool:
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(_same_state(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b):
        return True
    return a == b


@pytest.fixture()
def recording_handlers():
    """Handlers for SIGTERM / SIGHUP that only record, so a signal the loop does not handle
    cannot kill pytest; restored after the test."""
    got: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in (signal.SIGTERM, signal.SIGHUP)}
    yield got
    for s, h in previous.items():
        signal.signal(s, h)


# ------------------------------------------------------------------ stop signals (fast)
class TestStopSignalsCheckpointAtAStepBoundary:
    """SIGINT, SIGTERM and SIGHUP in the middle of an update: the loop finishes the step,
    writes a checkpoint whose step, buffer and agent agree (no half update), stops
    (KeyboardInterrupt; exit status 143 / 129), restores the previous handlers, and
    ``--resume`` continues exactly like a run that had ended at that step."""

    @pytest.mark.parametrize("sig, expected", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, 143),
                                               (signal.SIGHUP, 129)])
    def test_signal_mid_update_checkpoints_the_whole_step(self, tmp_path, recording_handlers, sig, expected):
        before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        _, result = _online(tmp_path / "sig", plan={10: [sig]})  # update 10 runs at step 15
        if expected is KeyboardInterrupt:
            assert isinstance(result, KeyboardInterrupt)
        else:
            assert isinstance(result, SystemExit) and result.code == expected
        assert recording_handlers == []  # the loop's handler took it, not the previous one
        assert {s: signal.getsignal(s) for s in before} == before  # and the previous ones are back
        saved = load_checkpoint(tmp_path / "sig" / "checkpoint.pt")
        assert saved["step"] == 15 and saved["buffer"]["size"] == 15
        assert saved["agent"]["started"] == saved["agent"]["finished"] == 10  # no half-applied update

        # the reference: a run that simply ended at step 15, then both resume to 40
        _online(tmp_path / "ref", total_steps=15)
        ref = load_checkpoint(tmp_path / "ref" / "checkpoint.pt")
        for key in ("agent", "buffer", "rng", "action_rng", "step", "episode"):
            assert _same_state(saved[key], ref[key]), key
        resumed, summary = _online(tmp_path / "sig", resume=True)
        ref_agent, _ = _online(tmp_path / "ref", resume=True)
        assert summary["step"] == 40 and resumed.finished == resumed.started == 35
        assert np.array_equal(resumed.w, ref_agent.w)
        for stream in ("train", "episodes", "eval"):
            rows = _rows(tmp_path / "sig" / f"{stream}.csv")
            assert rows == _rows(tmp_path / "ref" / f"{stream}.csv") or stream == "eval", stream
        steps = [r["step"] for r in _rows(tmp_path / "sig" / "train.csv")]
        assert steps == list(range(10, 41, 5))  # nothing lost, nothing repeated

    def test_second_ctrl_c_stops_at_once_and_keeps_the_last_checkpoint(self, tmp_path):
        agent, result = _online(tmp_path / "r", plan={10: [signal.SIGINT, signal.SIGINT]})
        assert isinstance(result, KeyboardInterrupt)
        assert agent.finished == 9  # stopped inside update 10, as asked
        saved = load_checkpoint(tmp_path / "r" / "checkpoint.pt")
        assert saved["step"] == 10 and saved["agent"]["started"] == saved["agent"]["finished"] == 5

    def test_signals_during_the_checkpoint_write_wait_for_it(self, tmp_path, monkeypatch):
        real = run_module.save_checkpoint

        def interrupted_save(path, state):
            if state["step"] == 20:
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C while writing
            return real(path, state)

        monkeypatch.setattr(run_module, "save_checkpoint", interrupted_save)
        _, result = _online(tmp_path / "w")
        assert isinstance(result, KeyboardInterrupt)
        saved = load_checkpoint(tmp_path / "w" / "checkpoint.pt")
        assert saved["step"] == 20 and saved["agent"]["started"] == saved["agent"]["finished"] == 15
        assert not (tmp_path / "w" / "checkpoint.pt.tmp").exists()

    def test_offline_loop_stops_the_same_way_and_resumes_exactly(self, tmp_path, recording_handlers):
        def offline(out: Path, plan=None, **kw):
            agent = CountingAgent(plan)
            buf = ReplayBuffer(2, 1, 100, seed=0)
            rng = np.random.default_rng(0)
            buf.add(rng.normal(size=(50, 2)), rng.uniform(-1, 1, (50, 1)), rng.normal(size=50),
                    rng.normal(size=(50, 2)), np.zeros(50), np.zeros(50))
            try:
                res: Any = run_offline(agent, buf, None, _cfg(out, **kw), dataset_fingerprint="toy")
            except SystemExit as exc:
                res = exc
            return agent, res

        _, result = offline(tmp_path / "cut", plan={17: [signal.SIGTERM]})
        assert isinstance(result, SystemExit) and result.code == 143
        saved = load_checkpoint(tmp_path / "cut" / "checkpoint.pt")
        assert saved["step"] == 17 and saved["agent"]["started"] == saved["agent"]["finished"] == 17
        resumed, _ = offline(tmp_path / "cut", resume=True)
        whole, _ = offline(tmp_path / "whole")
        assert resumed.finished == whole.finished == 40 and np.array_equal(resumed.w, whole.w)
        assert _rows(tmp_path / "cut" / "train.csv") == _rows(tmp_path / "whole" / "train.csv")

    def test_a_signal_after_the_last_step_is_passed_on(self, tmp_path, recording_handlers, monkeypatch):
        """A signal that lands after the last step boundary is raised again under the
        restored handler rather than swallowed (the run has finished and checkpointed)."""
        real = signals_module._StopSignals.restore

        def late_signal(stop):
            os.kill(os.getpid(), signal.SIGTERM)
            real(stop)

        monkeypatch.setattr(signals_module._StopSignals, "restore", late_signal)
        _, summary = _online(tmp_path / "late")
        assert summary["step"] == 40 and recording_handlers == [signal.SIGTERM]
        assert load_checkpoint(tmp_path / "late" / "checkpoint.pt")["step"] == 40

    def test_ignored_signals_stay_ignored_and_threads_are_left_alone(self, tmp_path):
        previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # what nohup does
        try:
            agent, summary = _online(tmp_path / "nohup", plan={3: [signal.SIGHUP]})
            assert summary["step"] == 40 and agent.finished == 35
            assert signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
        finally:
            signal.signal(signal.SIGHUP, previous)
        results: list[Any] = []
        thread = threading.Thread(target=lambda: results.append(_online(tmp_path / "thread")))
        thread.start()
        thread.join()
        assert results[0][1]["step"] == 40  # no signal.signal outside the main thread


# ------------------------------------------------------ stop signals on a real run (slow)
#: The first checkpoint (after which the signal comes) at step 150: after the first causal
#: fit (step 100) and 50 updates, so the state compared holds a fit, Adam moments and a
#: partly filled buffer; every step before it is paid twice (the run and its reference).
CHECKPOINT_EVERY, LEARNING_STARTS = 150, 100


def _sac_cmd(out: Path) -> list[str]:
    return [sys.executable, str(ROOT / "integrations" / "sac_ace.py"), "--env", "Pendulum-v1", "--algo", "ace",
            "--total-steps", "20000", "--learning-starts", str(LEARNING_STARTS), "--hidden", "32", "--batch-size",
            "32", "--causal-sample-size", "100", "--causal-interval", "100", "--checkpoint-every", str(CHECKPOINT_EVERY),
            "--eval-every", "100000", "--eval-episodes", "1", "--buffer-size", "10000", "--out", str(out),
            "--device", "cpu", "--no-progress", "--seed", "3", "--threads", "1"]


def _default_stop_signals() -> None:
    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        signal.signal(getattr(signal, name), signal.SIG_DFL)


@pytest.mark.slow
class TestSignalsOnARealRun:
    """``integrations/sac_ace.py`` stopped by SIGTERM, SIGHUP, SIGINT or SIGKILL at a random
    moment: the checkpoint holds exactly the steps and updates applied, equals bit for bit
    the checkpoint of a run that ended at that step, and both resume to the same final
    parameters and logs."""

    @pytest.fixture(autouse=True)
    def no_final_plots(self, monkeypatch):
        """The in-process runs skip the loop's closing PNG plots (about 1-2 s of matplotlib
        each, three runs a test): nothing here reads them, and tests/test_sac_ace.py checks them."""
        monkeypatch.setattr(run_module, "final_figures", lambda *args, **kwargs: {})

    @pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL],
                             ids=lambda s: signal.Signals(s).name)
    def test_random_moment_signal_resumes_with_nothing_lost_or_repeated(self, tmp_path, sig):
        from integrations.sac_ace import SACConfig, train

        out = tmp_path / "signalled"
        delay = random.uniform(0.0, 1.5)
        # default dispositions in the child: a test runner started under nohup (SIGHUP
        # ignored) or as a background job (SIGINT ignored) would pass its SIG_IGN on, and
        # the loop rightly keeps a signal that was ignored when it started ignored
        proc = subprocess.Popen(_sac_cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                preexec_fn=_default_stop_signals)
        ckpt = out / "checkpoint.pt"
        deadline = time.time() + 450
        try:
            while not ckpt.is_file():
                if proc.poll() is not None:
                    pytest.fail(f"training exited early: {proc.stderr.read().decode()[-2000:]}")
                if time.time() > deadline:
                    pytest.fail("no checkpoint after 450 s")
                time.sleep(0.1)
            time.sleep(delay)
            proc.send_signal(sig)
            rc = proc.wait(timeout=120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        err = proc.stderr.read().decode()[-2000:]
        expected_rc = {signal.SIGTERM: 143, signal.SIGHUP: 129, signal.SIGINT: -signal.SIGINT,
                       signal.SIGKILL: -signal.SIGKILL}[sig]
        assert rc == expected_rc, f"delay {delay:.2f}s, rc {rc}: {err}"
        saved = load_checkpoint(ckpt)
        k = saved["step"]
        if sig == signal.SIGKILL:
            assert k % CHECKPOINT_EVERY == 0
        # the checkpoint holds exactly k environment steps and the updates that followed them
        assert saved["buffer"]["size"] == k and saved["agent"]["ace"]["causal"]["steps"] == k
        assert saved["agent"]["updates"] == max(0, k - LEARNING_STARTS), f"delay {delay:.2f}s"

        cfg = SACConfig(**{f.name: saved["config"][f.name] for f in dataclasses.fields(SACConfig)})
        ref_cfg = dataclasses.replace(cfg, out=str(tmp_path / "reference"), total_steps=k)
        train(ref_cfg)
        ref = load_checkpoint(tmp_path / "reference" / "checkpoint.pt")
        for key in ("agent", "buffer", "rng", "action_rng", "step", "episode"):
            diff = _differences(saved[key], ref[key], key)
            assert not diff, f"{diff[:10]} differ (signal at step {k}, delay {delay:.2f}s)"
        a = train(dataclasses.replace(cfg, resume=True, total_steps=k + 100))["agent"]
        b = train(dataclasses.replace(ref_cfg, resume=True, total_steps=k + 100))["agent"]
        assert not _differences(a.state_dict(), b.state_dict(), "agent")
        for stream in ("train", "episodes"):
            assert _rows(out / f"{stream}.csv") == _rows(tmp_path / "reference" / f"{stream}.csv"), stream


# -------------------------------------------------------------------- bad checkpoint files
class TestBadCheckpointFilesAreNamed:
    """An empty, random, truncated or foreign checkpoint, or one of another kind of run, is
    refused on ``--resume`` with a CheckpointError naming the file and what is wrong."""

    def _resume(self, out: Path) -> None:
        _online(out, resume=True)

    @pytest.mark.parametrize("content, message", [
        (b"", "is empty"),
        (os.urandom(4096), "is not a torch checkpoint|not a readable torch file"),
        (b"PK\x03\x04" + os.urandom(200), "not a readable torch file"),
    ])
    def test_unreadable_files(self, tmp_path, content, message):
        out = tmp_path / "run"
        out.mkdir()
        (out / "checkpoint.pt").write_bytes(content)
        with pytest.raises(CheckpointError, match=message) as err:
            self._resume(out)
        assert str(out / "checkpoint.pt") in str(err.value)

    def test_truncated_checkpoint(self, tmp_path):
        _online(tmp_path / "run", total_steps=10)
        path = tmp_path / "run" / "checkpoint.pt"
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
        with pytest.raises(CheckpointError, match="truncated, corrupt"):
            self._resume(tmp_path / "run")

    def test_foreign_torch_file(self, tmp_path):
        out = tmp_path / "run"
        out.mkdir()
        torch.save(torch.nn.Linear(2, 2).state_dict(), out / "checkpoint.pt")
        with pytest.raises(CheckpointError, match="not an ace-plug checkpoint.*weight"):
            self._resume(out)

    def test_checkpoint_of_another_kind_of_run(self, tmp_path):
        out = tmp_path / "run"
        save_checkpoint(out / "checkpoint.pt", {"agent": {}, "buffer_rng": {}, "step": 3})  # offline-shaped
        with pytest.raises(CheckpointError, match=r"lacks \['buffer', 'rng', 'action_rng', 'episode', 'config'\]"):
            self._resume(out)

    def test_agent_state_that_does_not_fit(self, tmp_path):
        _online(tmp_path / "run", total_steps=10)
        path = tmp_path / "run" / "checkpoint.pt"
        state = load_checkpoint(path)
        del state["agent"]["w"]
        save_checkpoint(path, state)
        with pytest.raises(CheckpointError, match="agent state does not fit this run .KeyError: 'w'"):
            self._resume(tmp_path / "run")


# ------------------------------------------------------------------------------ disk full
class TestDiskFull:
    """A full disk while checkpointing: an OSError(ENOSPC) saying "no space left on
    <mount> ... while writing the checkpoint <path>", no ``.tmp`` left behind, and the
    previous checkpoint intact."""

    @staticmethod
    def _full_disk_save(obj, fh, *args, **kwargs):
        fh.write(b"partial data")
        raise OSError(errno.ENOSPC, "No space left on device")

    def test_save_checkpoint(self, tmp_path, monkeypatch):
        path = save_checkpoint(tmp_path / "checkpoint.pt", {"step": 1})
        monkeypatch.setattr(checkpoint_module.torch, "save", self._full_disk_save)
        with pytest.raises(OSError, match="no space left on .* while writing the checkpoint") as err:
            save_checkpoint(path, {"step": 2})
        assert err.value.errno == errno.ENOSPC and str(path) in str(err.value)
        assert not path.with_suffix(".pt.tmp").exists()
        monkeypatch.undo()
        assert load_checkpoint(path)["step"] == 1

    def test_in_the_loop(self, tmp_path, monkeypatch):
        _online(tmp_path / "run", total_steps=10)
        monkeypatch.setattr(checkpoint_module.torch, "save", self._full_disk_save)
        with pytest.raises(OSError, match="no space left on"):
            _online(tmp_path / "run", resume=True, total_steps=20)
        monkeypatch.undo()
        assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 10
        assert not (tmp_path / "run" / "checkpoint.pt.tmp").exists()


# ------------------------------------------------------------------ resume with other settings
class TestResumeWithOtherSettings:
    """``--resume`` with settings other than the checkpoint's is refused, naming each field
    and both values, except for the fields of RESUME_MAY_DIFFER and when
    ``resume_override`` is set."""

    def test_changed_training_settings_are_refused(self, tmp_path):
        _online(tmp_path / "run", total_steps=10)
        with pytest.raises(ValueError, match=r"algo: 'counting' in the checkpoint, 'other' now") as err:
            _online(tmp_path / "run", resume=True, algo="other")
        assert "--resume-override" in str(err.value)
        with pytest.raises(ValueError, match=r"seed: 0 in the checkpoint, 1 now; learning_starts: 5 in the checkpoint, 7 now"):
            _online(tmp_path / "run", resume=True, learning_starts=7, seed=1)
        assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 10  # untouched

    def test_bookkeeping_settings_may_change(self, tmp_path):
        _online(tmp_path / "run", total_steps=10)
        _, summary = _online(tmp_path / "run", resume=True, total_steps=20, eval_every=7, log_every=2,
                             checkpoint_every=3, eval_episodes=2, threads=1, device="cpu")
        assert summary["step"] == 20
        assert {"total_steps", "out", "device", "eval_every", "checkpoint_every", "log_every"} <= RESUME_MAY_DIFFER

    def test_override_accepts_other_settings(self, tmp_path):
        _online(tmp_path / "run", total_steps=10)
        agent = CountingAgent()
        cfg = _cfg(tmp_path / "run", resume=True, learning_starts=7)
        cfg.resume_override = True  # the --resume-override flag
        summary = run_off_policy(agent, Walk(), Walk(), ReplayBuffer(2, 1, 1000, seed=0), cfg)
        assert summary["step"] == 40 and agent.started == 5 + 30

    def test_offline_loop_checks_too(self, tmp_path):
        buf = ReplayBuffer(2, 1, 10, seed=0)
        buf.add(np.zeros((5, 2)), np.zeros((5, 1)), np.zeros(5), np.zeros((5, 2)), np.zeros(5), np.zeros(5))
        run_offline(CountingAgent(), buf, None, _cfg(tmp_path / "off", total_steps=5))
        with pytest.raises(ValueError, match=r"updates_per_step: 1 in the checkpoint, 2 now"):
            run_offline(CountingAgent(), buf, None, _cfg(tmp_path / "off", total_steps=9, resume=True,
                                                         updates_per_step=2))


# ------------------------------------------------------------------ the causal-fit worker


class TestCausalWorkerIgnoresTerminalSignals:
    """A terminal's Ctrl-C (or hang-up) reaches every process of the foreground group: the
    background causal-fit worker ignores SIGINT and SIGHUP, so a fit in flight still lands
    while the trainer finishes its step and checkpoints; the trainer decides when it ends."""

    @pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGHUP])
    def test_fit_in_flight_survives_the_signal(self, signum: int) -> None:
        from ace_plug import CausalWeights
        from ace_plug.synthetic import synthetic_transitions
        from tests.test_bad_input_causal import misbehaving_estimator

        s, a, r, _ = synthetic_transitions(200, 3, 2, seed=0)
        with CausalWeights(2, sample_size=200, interval=200, method=misbehaving_estimator,
                           method_options={"sleep": 1.5}, background=True) as cw:
            cw.add(s, a, r)
            cw.maybe_refit()
            pid = cw.diagnostics["worker_pid"]
            assert cw.pending and pid is not None
            time.sleep(0.8)  # let the child install its handlers and start the fit
            os.kill(pid, signum)
            assert cw.wait(timeout=30.0) is True
            assert cw.diagnostics["status"] == "fitted" and cw.diagnostics["worker_pid"] == pid
