"""Saying when ACE is SAC: fits that give all-ones weights (every effect pruned) and skipped
fits are counted, logged by ``ACE.progress()``, warned about once per run, summed up at the
end of a run, and kept across a checkpoint (issue 13, part 2)."""

from __future__ import annotations

import logging
import pickle

import numpy as np
import pytest
import torch

from ace_plug import ACE
from ace_plug.causal import UNIFORM_ATOL, CausalWeights, is_uniform, weight_spread
from ace_plug.causal.tracker import SAC_WARNING

N = 500


def _no_effect(seed: int, n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reward depends on the state only: the adaptive lasso prunes every action."""
    rng = np.random.default_rng(seed)
    s, a = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    return s, a, 2.0 * s[:, 0] + rng.uniform(-0.1, 0.1, n)


def _effect(seed: int, n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """r = 2 a0 - a2 + s0 + noise: the weights favour a0."""
    rng = np.random.default_rng(seed)
    s, a = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    return s, a, 2.0 * a[:, 0] - a[:, 2] + s[:, 0] + rng.uniform(-0.1, 0.1, n)


def _constant(n: int = N) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A sparse task before its first success: the reward is 0 throughout, the fit is skipped."""
    rng = np.random.default_rng(9)
    return rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3)), np.zeros(n)


def _sac_warnings(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno == logging.WARNING and SAC_WARNING in r.getMessage()]


def _tracker(**kw: object) -> CausalWeights:
    return CausalWeights(3, sample_size=N, interval=N, **kw)


def _feed(cw: CausalWeights, data: tuple[np.ndarray, np.ndarray, np.ndarray]) -> bool:
    cw.add(*data)
    return cw.maybe_refit()


def test_helpers() -> None:
    assert is_uniform(np.ones(4, dtype=np.float32)) and is_uniform([1.0 + UNIFORM_ATOL / 2, 1.0 - UNIFORM_ATOL / 2])
    assert not is_uniform([1.0 + 3 * UNIFORM_ATOL, 1.0 - 3 * UNIFORM_ATOL])
    assert weight_spread([0.5, 1.0, 1.5]) == 3.0 and weight_spread([1.0, 1.0]) == 1.0
    assert weight_spread([0.0, 2.0]) == float("inf")
    with pytest.raises(ValueError, match="non-empty array of finite values"):
        weight_spread([np.nan, 1.0])


def test_pruned_fits_are_counted_warned_once_and_summed_up(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="ace_plug.causal")
    cw = _tracker()
    assert _feed(cw, _no_effect(0))
    rec = cw.history[-1]
    assert rec.uniform and np.all(rec.effects == 0.0) and np.all(cw.weights == 1.0)
    d = cw.diagnostics
    assert (d["fits"], d["uniform_fits"], d["skips"], d["weight_spread"]) == (1, 1, 0, 1.0)
    [warning] = _sac_warnings(caplog)
    assert warning.name == "ace_plug.causal"
    assert f"step {N}" in warning.getMessage() and "found no effect of any action" in warning.getMessage()
    assert _feed(cw, _no_effect(1))  # a second uniform fit: counted, not warned again
    assert cw.diagnostics["uniform_fits"] == 2 and len(_sac_warnings(caplog)) == 1
    assert cw.summary_line() == (
        "2 of 2 fits gave uniform weights (0 skipped): no fit found an effect, "
        "so ACE's entropy was plain SAC's throughout"
    )
    assert _feed(cw, _effect(2))  # a fit with effects: not uniform
    d = cw.diagnostics
    assert (d["fits"], d["uniform_fits"]) == (3, 2) and not cw.history[-1].uniform
    w = cw.weights.astype(np.float64)
    assert d["weight_spread"] == pytest.approx(w.max() / w.min(), rel=1e-12) and d["weight_spread"] > 2.0
    assert cw.summary_line() == "2 of 3 fits gave uniform weights (0 skipped)"


def test_skipped_fits_count_and_warn_only_while_the_weights_are_uniform(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="ace_plug.causal")
    cw = _tracker()
    assert not _feed(cw, _constant())  # skipped, weights still all 1: ACE is SAC
    assert cw.diagnostics["status"] == "skipped" and cw.diagnostics["skips"] == 1
    [warning] = _sac_warnings(caplog)
    assert "skipped (constant-reward)" in warning.getMessage()
    assert _feed(cw, _no_effect(0))  # then a uniform fit: no second warning
    assert len(_sac_warnings(caplog)) == 1
    assert cw.summary_line().startswith("1 of 1 fits gave uniform weights (1 skipped): no fit found an effect")

    caplog.clear()
    cw2 = _tracker()
    assert _feed(cw2, _effect(0))
    assert not _feed(cw2, _constant())  # skipped, but the weights from the first fit stay
    assert cw2.diagnostics["skips"] == 1 and not is_uniform(cw2.weights)
    assert _sac_warnings(caplog) == []  # ACE is not SAC here: nothing to warn about
    assert cw2.summary_line() == "0 of 1 fits gave uniform weights (1 skipped)"


def test_failures_appear_in_the_summary() -> None:
    cw = _tracker(method=_raises, background=False)
    assert not _feed(cw, _effect(0))
    assert cw.summary_line() == (
        "0 of 0 fits gave uniform weights (0 skipped, 1 failed): no fit produced weights, "
        "so ACE's entropy was plain SAC's throughout"
    )


def _raises(states: np.ndarray, actions: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    raise RuntimeError("boom")


def test_ace_progress_keys_and_summary() -> None:
    actor = torch.nn.Linear(3, 6)
    with ACE(3, actor, causal_sample_size=N, causal_interval=N, reset=False) as ace:
        p = ace.progress()
        assert (p["causal/uniform_fits"], p["causal/skipped_fits"], p["causal/weight_spread"]) == (0, 0, 1.0)
        ace.observe(*_constant())
        ace.observe(*_no_effect(0))
        p = ace.progress()
        assert (p["causal/fits"], p["causal/uniform_fits"], p["causal/skipped_fits"]) == (1, 1, 1)
        assert p["causal/weight_spread"] == 1.0 and "causal_skips" not in p  # one name per number
        assert ace.observe(*_effect(1))
        p = ace.progress()
        w = ace.weights.double()
        assert p["causal/weight_spread"] == pytest.approx(float(w.max() / w.min()), rel=1e-12)
        assert p["causal/uniform_fits"] == 1
        assert ace.causal_summary() == "1 of 2 fits gave uniform weights (1 skipped)"
    with ACE(3, actor, causal=False, reset=False) as sac:
        assert sac.causal_summary() is None
        assert not any(k.startswith("causal") for k in sac.progress())


def test_the_loop_logs_the_keys_as_they_are(tmp_path) -> None:
    """integrations.common.loop flattens progress() into train.csv (and TensorBoard) unchanged."""
    from integrations.common.runlog import RunLogger, read_csv
    from integrations.common.runtime.run import _scalars

    with ACE(3, causal_sample_size=N, causal_interval=N, reset=False) as ace:
        ace.observe(*_no_effect(0))
        flat = _scalars(ace.progress())
    assert {k: flat[k] for k in ("causal/fits", "causal/uniform_fits", "causal/skipped_fits", "causal/weight_spread")} == {
        "causal/fits": 1.0, "causal/uniform_fits": 1.0, "causal/skipped_fits": 0.0, "causal/weight_spread": 1.0}
    logger = RunLogger(tmp_path, tensorboard=False)
    logger.log("train", N, flat)
    logger.close()
    [row] = read_csv(tmp_path / "train.csv")
    assert row["causal/uniform_fits"] == 1.0 and row["causal/weight_spread"] == 1.0


def test_counts_and_the_warning_survive_resume(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    actor = torch.nn.Linear(3, 6)
    ace = ACE(3, actor, causal_sample_size=N, causal_interval=N, reset=False)
    ace.observe(*_constant())
    ace.observe(*_no_effect(0))
    state = ace.state_dict()
    ace.close()
    assert len(_sac_warnings(caplog)) == 1
    with ACE(3, actor, causal_sample_size=N, causal_interval=N, reset=False) as resumed:
        resumed.load_state_dict(pickle.loads(pickle.dumps(state)))
        p = resumed.progress()
        assert (p["causal/fits"], p["causal/uniform_fits"], p["causal/skipped_fits"]) == (1, 1, 1)
        resumed.observe(*_no_effect(1))  # uniform again: the resumed run does not warn twice
        assert resumed.progress()["causal/uniform_fits"] == 2
        assert len(_sac_warnings(caplog)) == 1
        assert resumed.causal_summary().startswith("2 of 2 fits gave uniform weights (1 skipped)")


def test_background_fits_are_counted_the_same_way(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING, logger="ace_plug.causal")
    with _tracker(background=True) as cw:
        cw.add(*_no_effect(0))
        assert not cw.maybe_refit() and cw.pending
        assert cw.wait()
        assert cw.history[-1].background and cw.diagnostics["uniform_fits"] == 1
        assert len(_sac_warnings(caplog)) == 1


def test_one_action_dimension_is_not_reported_as_no_effect(caplog: pytest.LogCaptureFixture) -> None:
    """With one action dimension w = dim A * softmax(B) = 1 for any effect: the warning says
    so instead of "found no effect", even where the fit found one."""
    from ace_plug.causal.tracker import ONE_DIMENSION

    caplog.set_level(logging.INFO, logger="ace_plug.causal")
    rng = np.random.default_rng(0)
    s, a = rng.uniform(-1, 1, (N, 3)), rng.uniform(-1, 1, (N, 1))
    cw = CausalWeights(1, sample_size=N, interval=N)
    cw.add(s, a, 3.0 * a[:, 0] + s[:, 0] + rng.uniform(-0.1, 0.1, N))
    assert cw.maybe_refit()
    assert abs(cw.effects[0] - 3.0) < 0.2 and np.all(cw.weights == 1.0)  # a real effect, weight 1
    messages = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert messages == [f"{ONE_DIMENSION} (logged once per run)"]
    assert not any("found no effect" in m for m in messages)
    assert cw.summary_line() == ("1 of 1 fits gave uniform weights (0 skipped): one action dimension, whose "
                                 "weight is 1 whatever a fit finds, so ACE's entropy was plain SAC's")
