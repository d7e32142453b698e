"""Bad-input guarantees of the causal-weights plug-in, one section per guarantee.

Each test class states its guarantee in its docstring; the tests hold it. Tests that start
a background worker process are marked ``slow`` (a fresh interpreter imports ace_plug).
"""

from __future__ import annotations

import copy
import logging
import os
import pickle
import subprocess
import sys
import textwrap
import time
import types
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import SyncVectorEnv

from ace_plug import (
    CausalWeights,
    CausalWeightTracker,
    VectorCausalWeightTracker,
    causal_weights,
    estimate_action_effects,
    fit_action_effects,
)
from ace_plug.synthetic import synthetic_transitions


def misbehaving_estimator(states, actions, rewards, result: str = "ok", sleep: float = 0.0):
    """A module-level estimator (the worker process imports it) that misbehaves on request."""
    if sleep:
        time.sleep(sleep)
    if result == "none":
        return None
    if result == "nan":
        return np.full(actions.shape[1], np.nan)
    if result == "inf":
        return np.full(actions.shape[1], np.inf)
    if result == "shape":
        return np.zeros(actions.shape[1] + 1)
    if result == "raise":
        raise RuntimeError("boom from the estimator")
    X = np.column_stack([states, actions, np.ones(len(rewards))])
    coef = np.linalg.lstsq(X, rewards, rcond=None)[0]
    return coef[states.shape[1] : states.shape[1] + actions.shape[1]]


class InPlaceEnv(gym.Env[np.ndarray, np.ndarray]):
    """Returns the *same* observation array every step, changed in place (as some envs do).

    obs = (t, 10 t); reward = t + 1 for the step taken at obs t.
    """

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float64)
        self._buf = np.zeros(2)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        self._buf[:] = (0, 0)
        return self._buf, {}

    def step(self, action: np.ndarray):
        reward = float(self.t + 1)
        self.t += 1
        self._buf[:] = (self.t, 10 * self.t)
        return self._buf, reward, False, False, {}


class DictObsEnv(gym.Env[dict, np.ndarray]):
    def __init__(self) -> None:
        self.observation_space = spaces.Dict(
            {"pos": spaces.Box(-1, 1, (2,), np.float64), "vel": spaces.Box(-1, 1, (3,), np.float64)}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action: np.ndarray):
        return self.observation_space.sample(), float(np.sum(action)), False, False, {}


def _failure_logged(caplog: pytest.LogCaptureFixture, text: str) -> bool:
    return any(r.levelno == logging.WARNING and text in r.getMessage() for r in caplog.records)


# ----------------------------------------------------------------------------------------
class TestObservationsAreCopied:
    """D_c holds the true (s_t, a_t, r_t), also when the env reuses its observation array."""

    def test_single_env_that_mutates_its_returned_array(self) -> None:
        env = CausalWeightTracker(InPlaceEnv(), sample_size=50, interval=50)
        env.reset(seed=0)
        actions = np.random.default_rng(0).uniform(-1, 1, (10, 2))
        for act in actions:
            env.step(act)
        obs, act, rew = env.tracker.buffer()
        t = np.arange(10.0)
        np.testing.assert_array_equal(obs, np.column_stack([t, 10 * t]))  # s_t, not s_{t+1}
        np.testing.assert_array_equal(act, actions)
        np.testing.assert_array_equal(rew, t + 1)

    @pytest.mark.parametrize("num_envs", [1, 2])
    def test_sync_vector_env_with_copy_false(self, num_envs: int) -> None:
        envs = SyncVectorEnv([InPlaceEnv] * num_envs, copy=False)
        envs = VectorCausalWeightTracker(envs, sample_size=50, interval=50)
        envs.reset(seed=0)
        actions = np.random.default_rng(1).uniform(-1, 1, (6, num_envs, 2))
        for act in actions:
            envs.step(act)
        obs, act, rew = envs.tracker.buffer()
        t = np.repeat(np.arange(6.0), num_envs)  # rows in sub-environment order per step
        np.testing.assert_array_equal(obs, np.column_stack([t, 10 * t]))
        np.testing.assert_array_equal(act, actions.reshape(6 * num_envs, 2))
        np.testing.assert_array_equal(rew, t + 1)
        envs.close()


# ----------------------------------------------------------------------------------------
class TestRewardRowIsScaleInvariant:
    """reward-row gives the same effects whatever the scale of the observation columns."""

    @pytest.mark.parametrize(
        "scales",
        [
            [1e-3, 1e-3, 1e-3, 1e-3],
            [1e3, 1e3, 1e3, 1e3],
            [1e-3, 1e-1, 1e1, 1e3],  # a mix, as real tasks have
            [1e6, 1e6, 1e6, 1e6],  # 1e6x the actions: lingam's raw-scale refit loses them
            [1e-3, 1.0, 1e3, 1e6],
        ],
    )
    def test_effects_do_not_depend_on_the_state_scale(self, scales: list[float]) -> None:
        s, a, r, true = synthetic_transitions(3000, 4, 3, seed=0)
        base = estimate_action_effects(s, a, r)
        np.testing.assert_allclose(base, true, atol=0.05)
        scaled = estimate_action_effects(s * np.asarray(scales), a, r)
        np.testing.assert_allclose(scaled, base, rtol=1e-7, atol=1e-9)
        ols = estimate_action_effects(s * np.asarray(scales), a, r, method="reward-ols")
        np.testing.assert_allclose(scaled[:2], ols[:2], atol=0.05)  # both right

    def test_action_and_reward_scales_map_back_to_raw_units(self) -> None:
        s, a, r, _ = synthetic_transitions(3000, 4, 3, seed=1)
        base = estimate_action_effects(s, a, r)
        # actions in units 1e-3 of the originals: effects per unit are 1e-3 as large
        np.testing.assert_allclose(estimate_action_effects(s, 1e3 * a, r), 1e-3 * base, rtol=1e-7)
        np.testing.assert_allclose(estimate_action_effects(s, a, 1e4 * r), 1e4 * base, rtol=1e-7)


# ----------------------------------------------------------------------------------------
class TestRowCountsMustMatch:
    """add() with observations, actions and rewards of different row counts raises a ValueError
    naming the counts; nothing is added."""

    def test_observation_rows_differ_from_action_rows(self) -> None:
        cw = CausalWeights(2, sample_size=1000)
        with pytest.raises(ValueError, match=r"300 != 600"):
            cw.add(np.zeros((300, 4)), np.zeros((600, 2)), np.zeros(600))
        with pytest.raises(ValueError, match=r"600 != 300"):
            cw.add(np.zeros((600, 1)), np.zeros((300, 2)), np.zeros(300))
        with pytest.raises(ValueError, match=r"\(5,\).*for 3 actions"):
            cw.add(np.zeros((3, 4)), np.zeros((3, 2)), np.zeros(5))
        assert cw.steps == 0 and len(cw) == 0

    def test_matching_rows_of_any_observation_shape_are_accepted(self) -> None:
        cw = CausalWeights(2, sample_size=100)
        assert cw.add(np.ones((3, 2, 2)), np.zeros((3, 2)), np.zeros((3, 1))) == 3
        assert cw.add(np.ones((1, 4)), np.zeros((1, 2)), 0.0) == 1
        assert cw.add(np.ones(4), np.zeros((1, 2)), [0.0]) == 1  # one row given flat
        obs, _, _ = cw.buffer()
        assert obs.shape == (5, 4)


# ----------------------------------------------------------------------------------------
class TestTemperatureNeverGivesNaN:
    """Any positive temperature gives finite weights summing to dim A; non-positive, NaN or
    non-numeric temperatures raise."""

    @pytest.mark.parametrize("temperature", [1e-310, 5e-324, 1e-300, 1e-12, 1e300, float("inf")])
    def test_finite_weights_at_any_positive_temperature(self, temperature: float) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # and no overflow warning either
            w = causal_weights([0.3, -1.0, 0.3, 0.2], temperature=temperature)
        assert np.isfinite(w).all() and abs(float(w.sum()) - 4.0) < 1e-5
        if temperature < 1e-10:  # all the mass on the argmax, ties split
            assert w.tolist() == [2.0, 0.0, 2.0, 0.0]
        if temperature > 1e100:
            np.testing.assert_allclose(w, 1.0, atol=1e-6)

    def test_tiny_temperature_in_a_fit(self) -> None:
        s, a, r, _ = synthetic_transitions(500, 3, 3, seed=2)
        cw = CausalWeights(3, sample_size=500, temperature=1e-310)
        cw.add(s, a, r)
        assert cw.refit() and cw.diagnostics["status"] == "fitted"
        assert cw.weights.tolist() == [3.0, 0.0, 0.0]  # the largest true effect is dimension 0

    @pytest.mark.parametrize(("temperature", "error"), [(0.0, ValueError), (-1.0, ValueError),
                                                        (float("nan"), ValueError), ("1", TypeError)])
    def test_bad_temperatures_raise(self, temperature: object, error: type[Exception]) -> None:
        with pytest.raises(error, match="temperature"):
            causal_weights([1.0, 2.0], temperature=temperature)  # type: ignore[arg-type]
        with pytest.raises(error, match="temperature"):
            CausalWeights(2, temperature=temperature)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------
BAD_RESULTS = ["none", "nan", "inf", "shape", "raise"]


class TestMisbehavingEstimatorFails:
    """An estimator returning None, NaN, inf or the wrong shape (or raising) is "failed" with
    reason "estimator-failed" and a WARNING, the weights are kept, in the foreground and the
    background alike."""

    @pytest.mark.parametrize("result", BAD_RESULTS)
    def test_foreground(self, result: str, caplog: pytest.LogCaptureFixture) -> None:
        s, a, r, _ = synthetic_transitions(200, 3, 2, seed=3)
        cw = CausalWeights(2, sample_size=200, method=misbehaving_estimator,
                           method_options={"result": result}, background=False)
        cw.add(s, a, r)
        with caplog.at_level(logging.WARNING, logger="ace_plug.causal"):
            assert cw.maybe_refit() is False
        d = cw.diagnostics
        assert (d["status"], d["reason"], d["failures"], d["skips"]) == ("failed", "estimator-failed", 1, 0)
        assert _failure_logged(caplog, "estimator-failed")
        assert cw.weights.tolist() == [1.0, 1.0]

    @pytest.mark.slow
    def test_background_is_classified_the_same(self, caplog: pytest.LogCaptureFixture) -> None:
        s, a, r, _ = synthetic_transitions(300, 3, 2, seed=3)
        with CausalWeights(2, sample_size=200, interval=1, method=misbehaving_estimator,
                           background=True) as cw:
            caplog.set_level(logging.WARNING, logger="ace_plug.causal")
            cw.add(s[:199], a[:199], r[:199])
            for t, result in enumerate(BAD_RESULTS, start=199):
                cw.method_options["result"] = result
                cw.add(s[t], a[t], r[t])  # one more step: a fit is due (interval=1)
                caplog.clear()
                cw.maybe_refit()
                assert cw.pending
                cw.wait(timeout=60)
                d = cw.diagnostics
                assert (d["status"], d["reason"]) == ("failed", "estimator-failed"), (result, d)
                assert _failure_logged(caplog, "estimator-failed"), result
            assert cw.diagnostics["failures"] == len(BAD_RESULTS) and cw.diagnostics["skips"] == 0
            assert cw.weights.tolist() == [1.0, 1.0]


# ----------------------------------------------------------------------------------------
class TestLateBackgroundFits:
    """A background fit more than one interval late says so in diagnostics and logs one
    WARNING; max_lag makes maybe_refit() wait for it."""

    @pytest.mark.slow
    def test_late_fit_is_reported_once(self, caplog: pytest.LogCaptureFixture) -> None:
        s, a, r, _ = synthetic_transitions(400, 3, 2, seed=4)
        caplog.set_level(logging.WARNING, logger="ace_plug.causal")
        with CausalWeights(2, sample_size=100, interval=50, method=misbehaving_estimator,
                           method_options={"sleep": 60.0}, background=True) as cw:
            cw.add(s[:100], a[:100], r[:100])
            cw.maybe_refit()
            assert cw.pending and cw.diagnostics["late"] is False
            cw.add(s[100:150], a[100:150], r[100:150])  # exactly one interval: not late yet
            cw.maybe_refit()
            d = cw.diagnostics
            assert (d["late"], d["pending_steps"], d["steps_late"]) == (False, 50, 0)
            assert "late" not in caplog.text
            for t in range(150, 180):  # the stepping loop goes on while the fit sleeps
                cw.add(s[t], a[t], r[t])
                cw.maybe_refit()
            d = cw.diagnostics
            assert (d["late"], d["pending_steps"], d["steps_late"], d["late_fits"]) == (True, 80, 30, 1)
            late = [rec for rec in caplog.records if "is late" in rec.getMessage()]
            assert len(late) == 1 and late[0].levelno == logging.WARNING  # once per late fit
            assert "step 100" in late[0].getMessage()

    @pytest.mark.slow
    def test_max_lag_waits_for_the_pending_fit(self) -> None:
        s, a, r, _ = synthetic_transitions(400, 3, 2, seed=5)
        with CausalWeights(2, sample_size=100, interval=50, method=misbehaving_estimator,
                           method_options={"sleep": 3.0}, background=True, max_lag=50) as cw:
            cw.add(s[:100], a[:100], r[:100])
            cw.maybe_refit()
            assert cw.pending
            cw.add(s[100:150], a[100:150], r[100:150])
            start = time.perf_counter()
            # lag 50 = max_lag: returns at once (the 3 s fit is still pending, nothing applied; no
            # wall-clock bound, which a loaded machine could break: timings belong in benchmarks/)
            assert cw.maybe_refit() is False
            assert cw.pending and not cw.history
            cw.add(s[150], a[150], r[150])
            assert cw.maybe_refit() is True  # lag 51 > max_lag: waits for the fit (3 s sleep)
            assert time.perf_counter() - start >= 2.0
            rec = cw.history[0]
            assert (rec.step, rec.applied_step, rec.background) == (100, 151, True)
            d = cw.diagnostics
            assert d["late_fits"] == 1 and d["pending_steps"] == 0  # the next fit started at once
            assert cw.pending


# ----------------------------------------------------------------------------------------
def _local_factory() -> Any:
    def local_estimator(states, actions, rewards):
        return np.zeros(actions.shape[1])

    return local_estimator


class TestUnpicklableEstimatorIsRefusedAtOnce:
    """With a background worker, an estimator the worker cannot receive (lambda, local
    function, one from __main__) raises a TypeError at construction that names it and says
    what to do; in the foreground it is accepted."""

    @pytest.mark.parametrize("kind", ["lambda", "local", "main"])
    def test_type_error_names_the_estimator(self, kind: str) -> None:
        if kind == "lambda":
            method = lambda s, a, r: np.zeros(a.shape[1])  # noqa: E731 - the case under test
        elif kind == "local":
            method = _local_factory()
        else:
            # a function as if defined in the main script (picklable, not importable there)
            method = types.FunctionType(misbehaving_estimator.__code__, {"np": np, "time": time}, "main_est",
                                        misbehaving_estimator.__defaults__)
            method.__module__ = "__main__"
            method.__qualname__ = "main_est"
        with pytest.raises(TypeError) as info:
            CausalWeights(2, method=method, background=True)
        text = str(info.value)
        name = {"lambda": "<lambda>", "local": "local_estimator", "main": "main_est"}[kind]
        assert name in text and "module level" in text and "background=False" in text
        with pytest.raises(TypeError, match="background=False"):
            CausalWeightTracker(InPlaceEnv(), method=method, background=True)
        # in the foreground it is fine
        s, a, r, _ = synthetic_transitions(100, 3, 2, seed=6)
        cw = CausalWeights(2, sample_size=100, method=method, background=False)
        cw.add(s, a, r)
        assert cw.refit()

    @pytest.mark.slow
    def test_switched_to_background_later_fails_fast_and_clearly(self, caplog: pytest.LogCaptureFixture) -> None:
        s, a, r, _ = synthetic_transitions(100, 3, 2, seed=6)
        with CausalWeights(2, sample_size=100, method=_local_factory(), background=False) as cw:
            cw.background = True  # past the constructor's check
            cw.add(s, a, r)
            caplog.set_level(logging.WARNING, logger="ace_plug.causal")
            cw.maybe_refit()
            cw.wait(timeout=30)
            d = cw.diagnostics  # the failure is the send's, not a "dead" worker's (no 5 s death wait)
            assert (d["status"], d["reason"]) == ("failed", "estimator-failed")
            assert "cannot send the job" in d["message"] and "worker died" not in d["message"]
            assert d["worker_pid"] is not None  # the worker itself is fine

    def test_unpicklable_option_is_refused(self) -> None:
        with pytest.raises(TypeError, match="option scale"):
            CausalWeights(2, method=misbehaving_estimator, method_options={"scale": lambda: 1},
                          background=True)


# ----------------------------------------------------------------------------------------
class TestCopiesAndPickles:
    """CausalWeights and the wrappers pickle and deep-copy at any time: the worker process is
    not copied, a pending fit is dropped in the copy (its diagnostics say so), and a tracker
    shared with tracker= stays shared."""

    @pytest.mark.slow
    def test_with_a_running_worker_before_and_after_close(self) -> None:
        s, a, r, _ = synthetic_transitions(300, 3, 2, seed=7)
        cw = CausalWeights(2, sample_size=100, interval=100, method=misbehaving_estimator,
                           method_options={"sleep": 30.0}, background=True)
        cw.add(s[:100], a[:100], r[:100])
        cw.maybe_refit()
        assert cw.pending and cw.diagnostics["worker_pid"] is not None
        for clone in (pickle.loads(pickle.dumps(cw)), copy.deepcopy(cw)):
            d = clone.diagnostics
            assert not clone.pending and d["worker_pid"] is None
            assert (d["status"], d["reason"]) == ("waiting", "dropped-on-copy")
            assert "step 100" in d["message"]
            for got, want in zip(clone.buffer(), cw.buffer(), strict=True):
                np.testing.assert_array_equal(got, want)
            # the copy makes its own worker when it next fits
            clone.method_options["sleep"] = 0.0
            clone.add(s[100:200], a[100:200], r[100:200])
            clone.maybe_refit()
            assert clone.pending and clone.wait(timeout=60)
            assert clone.history[-1].step == 200 and clone.diagnostics["worker_pid"] != cw.diagnostics["worker_pid"]
            clone.close()
        assert cw.pending  # the original's fit is untouched
        cw.close()
        for clone in (pickle.loads(pickle.dumps(cw)), copy.deepcopy(cw)):
            assert clone.diagnostics["worker_pid"] is None and clone.steps == 100

    @pytest.mark.slow
    def test_shared_tracker_with_a_running_worker(self) -> None:
        s, a, r, _ = synthetic_transitions(100, 3, 1, seed=8)
        with CausalWeights(1, sample_size=100, method=misbehaving_estimator,
                           method_options={"sleep": 30.0}, background=True) as shared:
            shared.add(s, a, r)
            shared.maybe_refit()
            assert shared.pending
            env = CausalWeightTracker(gym.make("Pendulum-v1"), tracker=shared)
            assert env.tracker is shared and shared.pending
            vec = VectorCausalWeightTracker(SyncVectorEnv([lambda: gym.make("Pendulum-v1")]), tracker=shared)
            assert vec.tracker is shared
            assert "tracker" not in env.spec.additional_wrappers[-1].kwargs

    @pytest.mark.slow
    def test_wrapped_env_with_a_running_worker_pickles(self) -> None:
        s, a, r, _ = synthetic_transitions(100, 5, 2, seed=8)
        env = CausalWeightTracker(DictObsEnv(), sample_size=100, method=misbehaving_estimator,
                                  method_options={"sleep": 30.0}, background=True)
        env.tracker.add(s, a, r)
        env.reset(seed=0)
        env.step(np.ones(2))  # the 101st transition: a fit is due and starts in the worker
        assert env.tracker.pending and env.tracker.diagnostics["worker_pid"] is not None
        for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
            assert clone.tracker.steps == 101 and not clone.tracker.pending
            assert clone.tracker.diagnostics["reason"] == "dropped-on-copy"
        env.close()
        assert pickle.loads(pickle.dumps(env)).tracker.steps == 101

    def test_dict_observation_wrapper_pickles(self) -> None:
        env = CausalWeightTracker(DictObsEnv(), sample_size=20, interval=20)
        env.reset(seed=0)
        env.step(np.ones(2))
        clone = pickle.loads(pickle.dumps(env))
        clone.step(np.ones(2))
        assert clone.tracker.steps == 2 and env.tracker.steps == 1
        assert clone.tracker.buffer()[0].shape == (2, 5)
        deep = copy.deepcopy(env)
        assert deep.tracker is not env.tracker and deep.tracker.steps == 1

    def test_state_dict_is_plain_types(self) -> None:
        s, a, r, _ = synthetic_transitions(300, 3, 2, seed=9)
        cw = CausalWeights(2, sample_size=150, interval=150)
        for t in range(300):
            cw.add(s[t], a[t], r[t])
            cw.maybe_refit()
        assert len(cw.history) == 2

        def check(value: object, where: str) -> None:
            if isinstance(value, dict):
                for k, v in value.items():
                    assert isinstance(k, str), where
                    check(v, f"{where}.{k}")
            elif isinstance(value, (list, tuple)):
                for i, v in enumerate(value):
                    check(v, f"{where}[{i}]")
            elif isinstance(value, np.ndarray):
                assert value.dtype != object, where
            else:
                assert value is None or type(value) in (int, float, str, bool), (where, type(value))

        check(cw.state_dict(), "state")


# ----------------------------------------------------------------------------------------
def _near_duplicate_states(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s, a, r, _ = synthetic_transitions(n, 6, 4, seed=seed)
    rng = np.random.default_rng(seed)
    # near-duplicate observation columns (common in real tasks) and a 0/1 reward: the LARS
    # path of the adaptive lasso warns "Regressors in active set degenerate" repeatedly
    s = np.column_stack([s, s[:, 0] + 1e-10 * rng.standard_normal(n), s[:, 2] + 1e-10 * rng.standard_normal(n)])
    return s, a, (r > np.median(r)).astype(float)


class TestFitWarningsAreCountedNotShown:
    """Warnings raised during a fit (scikit-learn's ConvergenceWarning on 0/1 rewards) do
    not escape; they are counted in the fit, its history record and the diagnostics."""

    def test_no_warning_escapes_and_the_count_is_kept(self) -> None:
        s, a, r = _near_duplicate_states(2000, 0)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fit = fit_action_effects(s, a, r)
            cw = CausalWeights(4, sample_size=2000)
            cw.add(s, a, r)
            assert cw.refit()
        assert caught == []
        assert fit.n_warnings > 0 and "ConvergenceWarning" in fit.warning_messages[0]
        assert cw.history[-1].warnings == fit.n_warnings
        assert cw.diagnostics["fit_warnings"] == fit.n_warnings
        assert "degenerate" in cw.diagnostics["fit_warning_messages"][0]
        assert np.isfinite(cw.weights).all()

    def test_clean_data_count_zero(self) -> None:
        s, a, r, _ = synthetic_transitions(1000, 3, 2, seed=1)
        fit = fit_action_effects(s, a, r)
        assert fit.n_warnings == 0 and fit.warning_messages == ()


# ----------------------------------------------------------------------------------------
class TestOneRewardValidation:
    """add() accepts a scalar, (1,) or (1, 1) reward for one transition on every call (first
    or later) without any warning, and raises our ValueError naming the shape otherwise."""

    @pytest.mark.parametrize("make", [float, lambda x: np.float32(x), lambda x: np.array(x),
                                      lambda x: np.array([x]), lambda x: np.array([[x]]), lambda x: [x]])
    def test_accepted_shapes_on_first_and_later_calls(self, make: Any) -> None:
        cw = CausalWeights(2, sample_size=10)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            for t in range(3):
                assert cw.add(np.full(3, t), np.zeros(2), make(t + 0.5)) == 1
        assert cw.buffer()[2].tolist() == [0.5, 1.5, 2.5]

    @pytest.mark.parametrize("later", [False, True])
    def test_wrong_size_raises_naming_the_shape(self, later: bool) -> None:
        cw = CausalWeights(2, sample_size=10)
        if later:
            cw.add(np.zeros(3), np.zeros(2), 1.0)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(ValueError, match=r"reward of one transition.*shape \(2,\)"):
                cw.add(np.zeros(3), np.zeros(2), np.array([1.0, 2.0]))
            with pytest.raises(ValueError, match=r"shape \(0,\)"):
                cw.add(np.zeros(3), np.zeros(2), [])
        assert cw.steps == int(later)


# ----------------------------------------------------------------------------------------
class TestImportWeight:
    """Importing ace_plug and running a reward-row fit imports neither lingam nor
    statsmodels, matplotlib, semopy, pygam or graphviz: nothing beyond what scikit-learn's
    linear models import by themselves (scikit-learn >= 1.x imports pandas when it is
    installed, in sklearn/utils/fixes.py, so pandas is held to that reference)."""

    HEAVY = ("lingam", "pandas", "statsmodels", "matplotlib", "semopy", "pygam", "graphviz", "sklearn")

    def _modules(self, body: str) -> list[str]:
        script = body + f"\nimport sys\nprint(sorted(m for m in {self.HEAVY!r} if m in sys.modules))\n"
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=False,
                             timeout=300, env={**os.environ, "PYTHONWARNINGS": "ignore"})
        assert out.returncode == 0, out.stderr
        return eval(out.stdout.strip().splitlines()[-1])  # a printed list of names

    @pytest.mark.slow
    def test_reward_row_does_not_import_lingam(self) -> None:
        got = self._modules(textwrap.dedent(
            """
            import ace_plug
            from ace_plug.synthetic import synthetic_transitions
            s, a, r, _ = synthetic_transitions(500, 4, 3)
            cw = ace_plug.CausalWeights(3, sample_size=500)
            cw.add(s, a, r)
            assert cw.maybe_refit()
            """
        ))
        reference = self._modules("import numpy, sklearn.linear_model")
        assert "sklearn" in got
        assert not {"lingam", "statsmodels", "matplotlib", "semopy", "pygam", "graphviz"} & set(got)
        assert set(got) <= set(reference), (got, reference)


# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(("method", "package"), [("directlingam", "lingam"), ("authors-lingam", "lingam"),
                                                  ("dagma", "dagma")])
@pytest.mark.parametrize("background", [False, True])
def test_an_estimator_without_its_library_fails_at_construction_naming_the_extra(monkeypatch, method, package,
                                                                                  background) -> None:
    """lingam and dagma are the [causal] extra: asking for their estimators without them is
    an ImportError with the pip line when the tracker is built (also for a background
    worker, which would otherwise fail at its first fit, mid-training)."""
    import importlib.util

    from ace_plug.causal import estimators

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a, **k: None if name == package else real(name, *a, **k))
    with pytest.raises(ImportError, match=rf"{method!r} needs the {package} package.*pip install 'ace-plug\[causal\]'"):
        CausalWeights(2, sample_size=50, method=method, background=background)
    with pytest.raises(ImportError, match=r"ace-plug\[causal\]"):
        estimators.estimate_action_effects(np.zeros((60, 2)), np.random.default_rng(0).normal(size=(60, 2)),
                                           np.random.default_rng(1).normal(size=60), method=method)
    CausalWeights(2, sample_size=50, method="reward-row")  # the default needs only scikit-learn
