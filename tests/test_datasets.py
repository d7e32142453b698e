"""Offline datasets (integrations/common/datasets/, integrations/make_dataset.py):
datasets the project makes round-trip through Minari and D4RL-format files, scores, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from integrations.common.checkpoint import save_checkpoint
from integrations.common.datasets import (
    D4RL_KEYS,
    DatasetError,
    OfflineDataset,
    d4rl_reference_scores,
    load_d4rl,
    load_dataset,
    load_minari,
    save_d4rl,
)
from integrations.common.envs import make_env
from integrations.make_dataset import MakeDatasetConfig, make_dataset


@pytest.fixture()
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


pytestmark = pytest.mark.usefixtures("one_torch_thread")

def _make(tmp_path: Path, **kw) -> dict:
    cfg = MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=450, seed=3, minari_id="ace/pendulum/random-v0",
                            d4rl_path=str(tmp_path / "pendulum-random.hdf5"), ref_min=-1500.0, ref_max=-150.0,
                            progress=False)
    return make_dataset(dataclasses.replace(cfg, **kw))


def _assert_same(a: OfflineDataset, b: OfflineDataset) -> None:
    for key in D4RL_KEYS:
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)


def test_made_dataset_is_real_environment_data(tmp_path, minari_root):
    ds = _make(tmp_path)["dataset"]
    assert len(ds) == 450 and ds.obs_dim == 3 and ds.action_dim == 1
    # Pendulum truncates at 200 steps; the step budget cuts the third episode at 50
    np.testing.assert_array_equal(np.flatnonzero(ds.timeouts), [199, 399, 449])
    assert not ds.terminals.any()
    # replaying the stored actions in a fresh environment gives the stored observations and rewards
    env = make_env("Pendulum-v1", 3)
    for ep, rows in enumerate(ds.iter_episodes()):
        obs, _ = env.reset(seed=3 + ep)
        np.testing.assert_allclose(obs, ds.observations[rows.start], rtol=1e-6)
        for t in range(rows.start, rows.stop):
            obs, r, *_ = env.step(ds.actions[t])
            np.testing.assert_allclose(obs, ds.next_observations[t], rtol=1e-5, atol=1e-6)
            assert r == pytest.approx(ds.rewards[t], rel=1e-5)
    assert np.all(np.abs(ds.actions) <= 2.0)


def test_minari_round_trip(tmp_path, minari_root):
    import minari

    made = _make(tmp_path)
    assert (minari_root / "ace" / "pendulum" / "random-v0" / "data" / "main_data.hdf5").is_file()
    loaded = load_minari("ace/pendulum/random-v0")
    _assert_same(loaded, made["dataset"])
    assert loaded.source == "minari" and loaded.env_id == "Pendulum-v1"
    assert (loaded.ref_min_score, loaded.ref_max_score) == (-1500.0, -150.0)
    np.testing.assert_array_equal(loaded.action_low, [-2.0]) and np.testing.assert_array_equal(loaded.action_high, [2.0])
    # the normalised score is Minari's own, times 100
    raw = minari.load_dataset("ace/pendulum/random-v0")
    assert raw.total_episodes == 3 and raw.total_steps == 450
    returns = loaded.episode_returns()
    np.testing.assert_allclose(loaded.normalized_score(returns), 100 * minari.get_normalized_score(raw, returns))
    np.testing.assert_allclose(returns, [float(np.sum(ep.rewards)) for ep in raw.iterate_episodes()], rtol=1e-5)
    env = loaded.make_env(0)
    assert env.observation_space.shape == (3,)
    _assert_same(load_dataset("ace/pendulum/random-v0"), made["dataset"])


@pytest.mark.parametrize("suffix", [".hdf5", ".npz"])
def test_d4rl_format_round_trip(tmp_path, minari_root, suffix):
    path = tmp_path / f"pendulum-random{suffix}"
    made = _make(tmp_path, d4rl_path=str(path), minari_id="none")
    assert made["minari_id"] is None and not minari_root.joinpath("ace").exists()
    for loaded in (load_d4rl(path), load_dataset(str(path))):
        _assert_same(loaded, made["dataset"])
        assert loaded.env_id == "Pendulum-v1" and (loaded.ref_min_score, loaded.ref_max_score) == (-1500.0, -150.0)
        np.testing.assert_array_equal(loaded.action_high, [2.0])
    if suffix == ".hdf5":  # the layout D4RL ships: top-level arrays, boolean flags
        with h5py.File(path) as f:
            assert set(D4RL_KEYS) <= set(f.keys())
            assert f["terminals"].dtype == bool and f["observations"].shape == (450, 3)


def test_d4rl_reference_scores_and_normalisation(tmp_path):
    assert d4rl_reference_scores("halfcheetah-medium-v2") == (-280.178953, 12135.0)
    assert d4rl_reference_scores("hopper-medium-replay-v2") == (-20.272305, 3234.3)
    assert d4rl_reference_scores("walker2d_medium_expert-v2") == (1.629008, 4592.3)
    assert d4rl_reference_scores("HalfCheetah-v5") == (-280.178953, 12135.0)
    assert d4rl_reference_scores("antmaze-umaze-v2") == (0.0, 1.0)
    assert d4rl_reference_scores("Ant-v5") == (-325.6, 3879.7)
    assert d4rl_reference_scores("maze2d-medium-v1") == (13.13, 277.39)
    assert d4rl_reference_scores("AdroitHandDoor-v1") == (-56.512833, 2880.5693087298737)
    assert d4rl_reference_scores("Pendulum-v1") is None
    # a file without reference attributes gets D4RL's from its name
    n = 6
    arrays = dict(observations=np.zeros((n, 17)), actions=np.zeros((n, 6)), rewards=np.ones(n),
                  next_observations=np.zeros((n, 17)), terminals=np.zeros(n, bool), timeouts=np.array([0, 0, 1] * 2, bool))
    path = tmp_path / "halfcheetah-medium-v2.npz"
    np.savez(path, **arrays)
    ds = load_d4rl(path)
    assert (ds.ref_min_score, ds.ref_max_score) == (-280.178953, 12135.0) and ds.env_id is None
    np.testing.assert_allclose(ds.normalized_score([-280.178953, 12135.0, 5000.0]),
                               [0.0, 100.0, 100 * (5000 + 280.178953) / (12135.0 + 280.178953)])
    np.testing.assert_array_equal(ds.episode_returns(), [3.0, 3.0])
    with pytest.raises(DatasetError, match="names no environment"):
        ds.make_env(0)
    unknown = load_d4rl(_write(tmp_path / "mine.npz", arrays))
    assert np.isnan(unknown.normalized_score(10.0))


def _write(path: Path, arrays: dict) -> Path:
    np.savez(path, **arrays)
    return path


def test_raw_d4rl_file_without_next_observations_is_rebuilt_like_qlearning_dataset(tmp_path):
    obs = np.arange(7, dtype=np.float32).reshape(7, 1) * np.ones((1, 2), np.float32)
    timeouts = np.array([0, 0, 1, 0, 0, 0, 0], bool)
    terminals = np.array([0, 0, 0, 0, 1, 0, 0], bool)
    path = tmp_path / "raw.hdf5"
    with h5py.File(path, "w") as f:
        f["observations"], f["actions"] = obs, np.zeros((7, 1), np.float32)
        f["rewards"], f["terminals"], f["timeouts"] = np.arange(7.0), terminals, timeouts
    ds = load_d4rl(path)
    # rows 2 (timeout: its successor is another episode's start) and 6 (last) are dropped
    np.testing.assert_array_equal(ds.rewards, [0, 1, 3, 4, 5])
    np.testing.assert_array_equal(ds.next_observations[:, 0], [1, 2, 4, 5, 6])
    np.testing.assert_array_equal(ds.terminals, [0, 0, 0, 1, 0])


def test_state_stats_are_mean_and_std_plus_eps():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(50, 3)) * [1.0, 2.0, 0.0] + [0.0, 1.0, 5.0]
    ds = OfflineDataset(obs, np.zeros((50, 1)), np.zeros(50), obs, np.zeros(50), np.zeros(50))
    mean, std = ds.state_stats()
    np.testing.assert_allclose(mean, obs.mean(0), rtol=1e-5)
    np.testing.assert_allclose(std, obs.std(0) + 1e-3, rtol=1e-5)
    assert std[2] == pytest.approx(1e-3)  # a constant column does not divide by zero


def test_bad_datasets_fail_clearly(tmp_path, minari_root):
    with pytest.raises(FileNotFoundError, match="no D4RL-format dataset file"):
        load_d4rl(tmp_path / "missing.hdf5")
    with pytest.raises(FileNotFoundError, match="MINARI_DATASETS_PATH"):
        load_dataset("ace/nothing/here-v0")
    n = 5
    good = dict(observations=np.zeros((n, 3)), actions=np.zeros((n, 1)), rewards=np.zeros(n),
                next_observations=np.zeros((n, 3)), terminals=np.zeros(n), timeouts=np.zeros(n))
    with pytest.raises(DatasetError, match=r"lacks the D4RL arrays \['rewards'\]"):
        load_d4rl(_write(tmp_path / "a.npz", {k: v for k, v in good.items() if k != "rewards"}))
    nan = {**good, "rewards": np.array([0.0, 0.0, np.nan, 0.0, 0.0])}
    with pytest.raises(DatasetError, match="rewards has NaN or inf entries .first at row 2"):
        load_d4rl(_write(tmp_path / "b.npz", nan))
    with pytest.raises(DatasetError, match="observations has NaN"):
        OfflineDataset(**{**good, "observations": np.full((n, 3), np.inf)})
    with pytest.raises(DatasetError, match="terminals has 4 rows but observations has 5"):
        load_d4rl(_write(tmp_path / "c.npz", {**good, "terminals": np.zeros(4)}))
    with pytest.raises(DatasetError, match="next_observations has shape"):
        OfflineDataset(**{**good, "next_observations": np.zeros((n, 2))})
    with pytest.raises(DatasetError, match="observations must be"):
        OfflineDataset(**{**good, "observations": np.zeros(n), "next_observations": np.zeros(n)})
    with pytest.raises(DatasetError, match="discrete"):
        OfflineDataset(**{**good, "actions": np.zeros((n, 1), np.int64)})
    with pytest.raises(DatasetError, match="empty"):
        OfflineDataset(**{k: v[:0] for k, v in good.items()})
    with pytest.raises(DatasetError, match="unknown D4RL file type"):
        save_d4rl(OfflineDataset(**good), tmp_path / "x.csv")
    with pytest.raises(DatasetError, match="observations of size"):
        OfflineDataset(**good, env_id="HalfCheetah-v5").make_env(0)
    with pytest.raises(ValueError, match="nothing to write"):
        _make(tmp_path, minari_id="none", d4rl_path="none")


def test_policy_dataset_acts_with_the_sac_checkpoint(tmp_path, minari_root):
    from integrations.sac_ace import SACAgent, SACConfig

    env = make_env("Pendulum-v1", 0)
    cfg = SACConfig(env="Pendulum-v1", algo="sac", hidden=16, device="cpu")
    torch.manual_seed(5)
    agent = SACAgent(3, env.action_space, cfg, torch.device("cpu"))
    ckpt = save_checkpoint(tmp_path / "checkpoint.pt", {"agent": agent.state_dict(), "config": dataclasses.asdict(cfg)})
    ds = _make(tmp_path, kind="policy", checkpoint=str(ckpt), deterministic=True, steps=60, minari_id="none")["dataset"]
    expected = np.stack([agent.act(o, deterministic=True) for o in ds.observations])
    np.testing.assert_allclose(ds.actions, expected, rtol=1e-5, atol=1e-6)
    # mixed: with random_fraction 1 every episode is random, so the actions differ from the policy's
    mixed = _make(tmp_path, kind="mixed", checkpoint=str(ckpt), random_fraction=1.0, steps=60, minari_id="none")["dataset"]
    assert not np.allclose(mixed.actions, np.stack([agent.act(o, deterministic=True) for o in mixed.observations]))
    with pytest.raises(ValueError, match="random_fraction"):
        _make(tmp_path, kind="mixed", random_fraction=1.5)


class TestFlagsAndReferencesAreValidated:
    """Terminals / timeouts are bool or exactly 0/1, and reference returns are finite with
    ref_max > ref_min; anything else is a DatasetError naming the dataset, field and value
    (a terminal of -1 or 2 would make the target's ``1 - terminal`` 2 or -1; equal references
    would give an infinite normalised score)."""

    n = 6

    def _good(self) -> dict:
        n = self.n
        return dict(observations=np.zeros((n, 3)), actions=np.zeros((n, 1)), rewards=np.zeros(n),
                    next_observations=np.zeros((n, 3)), terminals=np.zeros(n), timeouts=np.zeros(n))

    @pytest.mark.parametrize("key", ["terminals", "timeouts"])
    @pytest.mark.parametrize("bad", [-1.0, 2.0, 0.5, np.nan])
    def test_flags_outside_zero_one_are_refused(self, tmp_path, key, bad):
        values = np.zeros(self.n)
        values[3] = bad
        path = _write(tmp_path / "bad.npz", {**self._good(), key: values})
        with pytest.raises(DatasetError, match=rf"{key} must be bool or exactly 0/1, but row 3 is {bad!r}") as err:
            load_d4rl(path)
        assert str(path) in str(err.value)

    def test_integer_flags_outside_zero_one_are_refused_and_bool_or_0_1_accepted(self):
        with pytest.raises(DatasetError, match="terminals must be bool or exactly 0/1, but row 0 is 2"):
            OfflineDataset(**{**self._good(), "terminals": np.array([2, 0, 0, 0, 0, 0])})
        flags = np.array([0, 1, 0, 0, 1, 0])
        for value in (flags.astype(bool), flags.astype(np.int64), flags.astype(np.float64), flags.astype(np.uint8)):
            ds = OfflineDataset(**{**self._good(), "terminals": value, "timeouts": value[::-1].copy()})
            assert ds.terminals.dtype == np.float32 and ds.terminals.tolist() == [0, 1, 0, 0, 1, 0]

    @pytest.mark.parametrize("ref", [(5.0, 5.0), (10.0, 0.0), (0.0, np.inf), (np.nan, 1.0), ("low", 1.0)])
    def test_bad_reference_returns_are_refused(self, tmp_path, ref):
        with pytest.raises(DatasetError, match="ref_m(ax|in)_score"):
            OfflineDataset(**self._good(), name="toy", ref_min_score=ref[0], ref_max_score=ref[1])
        path = _write(tmp_path / "refs.npz", self._good())
        ds = load_d4rl(path)
        with pytest.raises(DatasetError, match="ref_m(ax|in)_score"):
            ds.with_reference(*ref)

    def test_references_from_a_file_are_checked(self, tmp_path):
        path = tmp_path / "refs.hdf5"
        with h5py.File(path, "w") as f:
            for k, v in self._good().items():
                f.create_dataset(k, data=v)
            f.attrs["ref_min_score"], f.attrs["ref_max_score"] = 3.0, 3.0
        with pytest.raises(DatasetError, match=r"ref_max_score 3.0 must be greater than ref_min_score 3.0"):
            load_d4rl(path)

    def test_make_dataset_refuses_equal_references(self, tmp_path, minari_root):
        with pytest.raises(DatasetError, match="must be greater"):
            _make(tmp_path, steps=20, ref_min=-150.0, ref_max=-150.0, minari_id="none")
