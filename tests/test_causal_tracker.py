"""CausalWeights: the local buffer D_c, the refit schedule, background fits, checkpoints."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from ace_plug import CausalWeights, causal_weights, estimate_action_effects
from ace_plug.synthetic import synthetic_transitions


def _alive(pid: int | None) -> bool:
    if pid is None:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def scripted_estimator(states, actions, rewards, mode: str = "ok"):  # noqa: ANN001, ANN201
    """A module-level estimator the worker process can import; misbehaves on request."""
    if mode == "raise":
        raise RuntimeError("boom from the estimator")
    if mode == "crash":
        os._exit(3)
    if mode == "hang":
        time.sleep(120)
    X = np.column_stack([states, actions, np.ones(len(rewards))])
    coef = np.linalg.lstsq(X, rewards, rcond=None)[0]
    return coef[states.shape[1] : states.shape[1] + actions.shape[1]]


def test_weights_are_ones_before_the_first_fit_and_float32() -> None:
    cw = CausalWeights(4, sample_size=100, interval=100)
    assert cw.weights.dtype == np.float32 and cw.weights.tolist() == [1.0] * 4
    assert cw.effects.tolist() == [0.0] * 4 and cw.history == []
    assert cw.diagnostics["status"] == "waiting" and cw.diagnostics["reason"] == "not-enough-data"
    assert cw.maybe_refit() is False
    w = cw.weights
    w[0] = 7.0  # a copy: the tracker is unchanged
    assert cw.weights[0] == 1.0


def test_ring_buffer_keeps_the_most_recent_in_order() -> None:
    cw = CausalWeights(1, sample_size=5, interval=100)
    for t in range(7):
        cw.add([t, -t], [10 * t], t)
    obs, act, rew = cw.buffer()
    assert rew.tolist() == [2, 3, 4, 5, 6] and act[:, 0].tolist() == [20, 30, 40, 50, 60]
    assert obs[:, 1].tolist() == [-2, -3, -4, -5, -6]
    assert len(cw) == 5 and cw.steps == 7
    cw.add(np.arange(16).reshape(8, 2), np.arange(8).reshape(8, 1), np.arange(8))  # batch > N
    obs, act, rew = cw.buffer()
    assert rew.tolist() == [3, 4, 5, 6, 7] and obs[0].tolist() == [6, 7] and cw.steps == 15
    with pytest.raises(ValueError):
        cw.add([0.0, 0.0], [1.0, 2.0], 0.0)  # wrong action dim
    with pytest.raises(ValueError):
        cw.add([0.0, 0.0, 0.0], [1.0], 0.0)  # wrong observation size


def test_refit_schedule_warmup_then_interval() -> None:
    s, a, r, _ = synthetic_transitions(200, 3, 2, seed=0)
    cw = CausalWeights(2, sample_size=100, interval=30, warmup=50)
    fitted_at = []
    for t in range(200):
        cw.add(s[t], a[t], r[t])
        if cw.maybe_refit():
            fitted_at.append(cw.steps)
    assert fitted_at == [50, 80, 110, 140, 170, 200]
    assert [h.step for h in cw.history] == fitted_at
    assert [h.samples for h in cw.history] == [50, 80, 100, 100, 100, 100]
    # the last fit is exactly the estimator on the last 100 transitions
    np.testing.assert_allclose(cw.effects, estimate_action_effects(s[100:], a[100:], r[100:]), atol=1e-12)
    np.testing.assert_allclose(cw.weights, causal_weights(cw.effects), rtol=1e-6)
    assert not cw.history[0].background and cw.history[0].method == "reward-row"


def test_weights_rank_effective_dimensions_after_one_refit() -> None:
    s, a, r, true = synthetic_transitions(3000, 6, 6, seed=1)
    cw = CausalWeights(6, sample_size=3000, interval=3000)
    cw.add(s, a, r)
    assert cw.maybe_refit()
    order = np.argsort(-cw.weights).tolist()
    effective = [i for i in np.argsort(-true) if true[i] > 0]
    assert order[: len(effective)] == effective  # [0, 1, 3, 4] by decreasing effect
    assert abs(float(cw.weights.sum()) - 6.0) < 1e-5


@pytest.mark.parametrize(("option", "value"), [("standardize", True), ("magnitude", True), ("temperature", 3.0)])
def test_weight_options(option: str, value: object) -> None:
    s, a, r, _ = synthetic_transitions(1000, 3, 3, seed=2)
    cw = CausalWeights(3, sample_size=1000, **{option: value})
    cw.add(s, a, r)
    cw.refit()
    effects = cw.standardized_effects if option == "standardize" else cw.effects
    kwargs = {k: v for k, v in [(option, value)] if k != "standardize"}
    np.testing.assert_allclose(cw.weights, causal_weights(effects, **kwargs), rtol=1e-6)
    np.testing.assert_allclose(
        cw.standardized_effects, cw.effects * a.std(axis=0) / r.std(), rtol=1e-9
    )


def test_bad_data_never_gives_nan_weights_and_diagnostics_say_why(caplog: pytest.LogCaptureFixture) -> None:
    s, a, r, _ = synthetic_transitions(600, 3, 2, seed=3)
    cw = CausalWeights(2, sample_size=300, interval=300)
    caplog.set_level(logging.INFO, logger="ace_plug.causal")
    # 1. a sparse task before its first success: constant reward
    cw.add(s[:300], a[:300], np.zeros(300))
    assert cw.maybe_refit() is False
    d = cw.diagnostics
    assert (d["status"], d["reason"], d["skips"], d["fits"]) == ("skipped", "constant-reward", 1, 0)
    assert cw.weights.tolist() == [1.0, 1.0] and "constant-reward" in caplog.text
    # 2. NaN / inf rows and a zero-padded observation column
    s2 = np.column_stack([s[300:], np.zeros(300)])
    s2[:5, 0] = np.nan
    r2 = r[300:].copy()
    r2[7] = np.inf
    cw2 = CausalWeights(2, sample_size=300, interval=300)
    cw2.add(s2, a[300:], r2)
    assert cw2.maybe_refit() is True
    d = cw2.diagnostics
    assert d["dropped_nonfinite"] == 6 and d["constant_state_columns"] == (3,)
    assert cw2.history[-1].samples == 294 and np.isfinite(cw2.weights).all()
    # 3. too few samples for the number of variables
    cw3 = CausalWeights(2, sample_size=8, interval=8)
    cw3.add(s[:8], a[:8], r[:8])
    assert cw3.maybe_refit() is False
    assert cw3.diagnostics["reason"] == "too-few-samples" and cw3.weights.tolist() == [1.0, 1.0]
    # 4. a failing estimator (synchronous): weights stay, logged, training goes on
    cw4 = CausalWeights(2, sample_size=300, method=scripted_estimator,
                        method_options={"mode": "raise"})
    cw4.add(s[:300], a[:300], r[:300])
    assert cw4.maybe_refit() is False
    assert cw4.diagnostics["status"] == "failed" and cw4.diagnostics["failures"] == 1
    assert "boom from the estimator" in cw4.diagnostics["message"]
    assert any(rec.levelno == logging.WARNING and "boom" in rec.getMessage() for rec in caplog.records)


def test_state_dict_round_trip_and_identical_continuation() -> None:
    s, a, r, _ = synthetic_transitions(500, 3, 2, seed=4)
    cw = CausalWeights(2, sample_size=120, interval=70, warmup=60)
    for t in range(250):
        cw.add(s[t], a[t], r[t])
        cw.maybe_refit()
    state = cw.state_dict()
    other = CausalWeights(2, sample_size=120, interval=70, warmup=60)
    other.load_state_dict(state)
    for got, want in zip(other.buffer(), cw.buffer(), strict=True):
        np.testing.assert_array_equal(got, want)
    assert other.steps == cw.steps == 250 and len(other) == 120
    np.testing.assert_array_equal(other.weights, cw.weights)
    np.testing.assert_array_equal(other.effects, cw.effects)
    assert [h.to_dict() for h in other.history] == [h.to_dict() for h in cw.history]
    assert other.diagnostics["fits"] == cw.diagnostics["fits"] == 3
    for t in range(250, 500):  # both continue identically
        for tracker in (cw, other):
            tracker.add(s[t], a[t], r[t])
            tracker.maybe_refit()
    assert [h.step for h in other.history] == [h.step for h in cw.history] == [60, 130, 200, 270, 340, 410, 480]
    np.testing.assert_array_equal(other.weights, cw.weights)
    with pytest.raises(ValueError):
        CausalWeights(3).load_state_dict(state)


@pytest.mark.slow
def test_background_fit_returns_at_once_and_swaps_in_later() -> None:
    s, a, r, true = synthetic_transitions(1500, 4, 3, seed=5)
    with CausalWeights(3, sample_size=1000, interval=1000, method="directlingam") as cw:
        assert cw.background  # slow methods default to the worker
        cw.add(s[:1000], a[:1000], r[:1000])
        assert cw.maybe_refit() is False  # started, not finished: still pending, nothing applied
        assert not cw.history
        assert cw.pending and cw.diagnostics["status"] == "pending"
        pid = cw.diagnostics["worker_pid"]
        assert _alive(pid) and pid != os.getpid()
        cw.add(s[1000:1200], a[1000:1200], r[1000:1200])  # training goes on meanwhile
        assert cw.wait(timeout=120)
        rec = cw.history[-1]
        assert (rec.step, rec.applied_step, rec.background, rec.method) == (1000, 1200, True, "directlingam")
        np.testing.assert_allclose(cw.effects, true, atol=0.15)
        # same as a synchronous DirectLiNGAM on the snapshot
        ref = estimate_action_effects(s[:1000], a[:1000], r[:1000], method="directlingam")
        np.testing.assert_allclose(cw.effects, ref, atol=1e-9)
    assert not _alive(pid)  # close() ends the worker


@pytest.mark.slow
def test_worker_exception_crash_and_hang_keep_the_last_weights(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    s, a, r, true = synthetic_transitions(400, 3, 3, seed=6)
    cw = CausalWeights(3, sample_size=200, interval=1, method=scripted_estimator,
                       background=True, fit_timeout=20.0)
    cw.add(s[:200], a[:200], r[:200])
    cw.maybe_refit()
    assert cw.wait(timeout=60) and cw.history[-1].background
    good = cw.weights
    assert np.argsort(-good).tolist() == [0, 1, 2]

    for mode, reason in [("raise", "estimator-failed"), ("crash", "worker-crashed"), ("hang", "timeout")]:
        cw.method_options["mode"] = mode
        if mode == "hang":
            cw.fit_timeout = cw._worker.timeout = 1.0  # type: ignore[union-attr]
        cw.add(s[200], a[200], r[200])
        cw.maybe_refit()
        pid = cw.diagnostics["worker_pid"]
        deadline = time.monotonic() + 60
        while cw.pending and time.monotonic() < deadline:
            cw.maybe_refit()  # the stepping loop keeps polling
            time.sleep(0.02)
        d = cw.diagnostics
        assert (d["status"], d["reason"]) == ("failed", reason), d
        np.testing.assert_array_equal(cw.weights, good)
        assert len(cw.history) == 1
        if mode != "raise":
            assert not _alive(pid)
    assert "boom from the estimator" in caplog.text and "timeout" in caplog.text
    assert cw.diagnostics["failures"] == 3

    cw.method_options["mode"] = "ok"  # a fresh worker serves the next fit
    cw.fit_timeout = cw._worker.timeout = 60.0  # type: ignore[union-attr]
    cw.add(s[201], a[201], r[201])
    cw.maybe_refit()
    assert cw.wait(timeout=60) and len(cw.history) == 2
    cw.close()
    cw.close()


@pytest.mark.slow
@pytest.mark.parametrize("ending", ["normal-exit", "killed"])
def test_no_stray_worker_after_the_interpreter_ends(ending: str) -> None:
    script = textwrap.dedent(
        f"""
        import os, signal, sys, time
        sys.path.insert(0, {os.path.dirname(__file__)!r})
        from test_causal_tracker import scripted_estimator
        from ace_plug import CausalWeights
        from ace_plug.synthetic import synthetic_transitions
        s, a, r, _ = synthetic_transitions(100, 3, 2, seed=0)
        cw = CausalWeights(2, sample_size=100, method=scripted_estimator,
                           method_options={{"mode": "hang"}}, background=True)
        cw.add(s, a, r)
        cw.maybe_refit()
        while cw.diagnostics["worker_pid"] is None:
            time.sleep(0.01)
        time.sleep(1.0)  # the worker is busy (hanging for 120 s)
        print(cw.diagnostics["worker_pid"], flush=True)
        if {ending!r} == "killed":
            os.kill(os.getpid(), signal.SIGKILL)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pid = int(out.stdout.strip().splitlines()[-1])
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(pid)


def test_the_wrappers_give_the_diagnostics_directly() -> None:
    """``env.diagnostics`` (also through outer wrappers) is the tracker's; ``env.tracker.diagnostics`` still works."""
    import gymnasium as gym

    from ace_plug import CausalWeightTracker, VectorCausalWeightTracker
    from ace_plug.synthetic import SyntheticCausalEnv

    env = CausalWeightTracker(SyntheticCausalEnv(state_dim=3, action_dim=2, episode_length=50),
                              sample_size=40, interval=40, method="reward-ols")
    outer = gym.wrappers.ClipAction(env)
    obs, _ = outer.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        outer.step(rng.uniform(-1, 1, 2))
    assert env.diagnostics["status"] == "waiting" and env.diagnostics["buffer_size"] == 30
    for _ in range(10):
        outer.step(rng.uniform(-1, 1, 2))
    got = outer.get_wrapper_attr("diagnostics")
    assert (got["status"], got["fits"], got["steps"]) == ("fitted", 1, 40)
    assert env.diagnostics == env.tracker.diagnostics == got
    outer.close()

    envs = VectorCausalWeightTracker(
        gym.vector.SyncVectorEnv([lambda: SyntheticCausalEnv(3, 2, episode_length=50) for _ in range(2)]),
        sample_size=40, interval=40, method="reward-ols")
    envs.reset(seed=0)
    for _ in range(20):
        envs.step(rng.uniform(-1, 1, (2, 2)))
    assert (envs.diagnostics["fits"], envs.diagnostics["steps"]) == (1, 40)
    assert envs.diagnostics == envs.tracker.diagnostics
    envs.close()
