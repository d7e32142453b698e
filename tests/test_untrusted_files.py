"""Files from elsewhere are data, never code: checkpoints and datasets cannot run anything.

Each class holds one guarantee. The payloads are harmless: they would only create a file
named ``pwned_<uuid>`` in the test's temporary directory, and every test checks that the
file does not exist afterwards (so a payload that ran would fail the test even if the
error raised were the expected one).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import uuid
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from integrations.common.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from integrations.common.datasets import (
    DatasetError,
    OfflineDataset,
    load_dataset,
    load_minari,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class _Payload:
    """Unpickles as ``os.system("touch <marker>")``: the classic pickle exploit."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture()
def marker(tmp_path) -> Path:
    path = tmp_path / f"pwned_{uuid.uuid4().hex}"
    yield path
    assert not path.exists(), "the payload ran"


@pytest.fixture()
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


def _sanity_the_payload_works(marker: Path) -> None:
    """The payload does run under a plain unpickler (so the tests below test something)."""
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.exists()
    marker.unlink()


class TestCheckpointsAreNeverUnpickled:
    """``load_checkpoint`` (every ``--resume``, ``make_dataset.py --checkpoint``) reads with
    ``torch.load(weights_only=True)``: a checkpoint carrying a pickled callable is refused
    with an error naming the file and saying it will not be unpickled; nothing runs."""

    def test_payload_is_real(self, marker):
        _sanity_the_payload_works(marker)

    @pytest.mark.parametrize("layout", ["zip", "legacy", "plain-pickle"])
    def test_pickled_callable_is_refused_and_not_run(self, tmp_path, marker, layout):
        path = tmp_path / "checkpoint.pt"
        state = {"agent": {"actor": _Payload(marker)}, "step": 10}
        if layout == "zip":
            torch.save(state, path)
        elif layout == "legacy":
            torch.save(state, path, _use_new_zipfile_serialization=False)
        else:
            path.write_bytes(pickle.dumps(state))
        with pytest.raises(CheckpointError, match="will not be unpickled") as err:
            load_checkpoint(path)
        assert str(path) in str(err.value)
        if layout != "plain-pickle":
            assert "system" in str(err.value)  # names what it wanted to call

    def test_payload_inside_an_ace_plug_shaped_file_is_refused(self, tmp_path, marker):
        path = tmp_path / "checkpoint.pt"
        torch.save({"format": "ace-plug-checkpoint", "version": 1, "state": {"agent": _Payload(marker)}}, path)
        with pytest.raises(CheckpointError, match="will not be unpickled"):
            load_checkpoint(path)

    def test_old_numpy_pickle_checkpoints_are_refused_with_advice(self, tmp_path):
        """What the previous code wrote (numpy arrays pickled) is refused, never unpickled."""
        path = tmp_path / "checkpoint.pt"
        torch.save({"agent": {}, "buffer": {"obs": np.zeros((3, 2), np.float32)}, "step": 3}, path)
        with pytest.raises(CheckpointError, match="older ace-plug or not by ace-plug; re-create it"):
            load_checkpoint(path)

    def test_resume_and_make_dataset_refuse_it(self, tmp_path, marker):
        from integrations.make_dataset import load_sac_policy
        from integrations.sac_ace import SACConfig, train

        out = tmp_path / "run"
        out.mkdir()
        torch.save({"agent": _Payload(marker), "config": {}}, out / "checkpoint.pt")
        with pytest.raises(CheckpointError, match="will not be unpickled"):
            train(SACConfig(env="Pendulum-v1", total_steps=10, learning_starts=5, hidden=8, batch_size=4,
                            out=str(out), resume=True, progress=False, device="cpu", eval_episodes=1))
        with pytest.raises(CheckpointError, match="will not be unpickled"):
            load_sac_policy(out / "checkpoint.pt", gym.make("Pendulum-v1"))

    def test_save_refuses_what_a_safe_load_could_not_rebuild(self, tmp_path, marker):
        """Objects that would need pickle are refused at save time, naming where they sit."""

        @dataclasses.dataclass
        class Fit:
            step: int

        with pytest.raises(TypeError, match=r"state\['agent'\]\['history'\]\[0\].*Fit"):
            save_checkpoint(tmp_path / "c.pt", {"agent": {"history": [Fit(3)]}})
        with pytest.raises(TypeError, match=r"state\['x'\].*_Payload"):
            save_checkpoint(tmp_path / "c.pt", {"x": _Payload(marker)})
        with pytest.raises(TypeError, match="object"):
            save_checkpoint(tmp_path / "c.pt", {"x": np.array([None, 1], dtype=object)})
        assert not (tmp_path / "c.pt").exists() and not (tmp_path / "c.pt.tmp").exists()


class TestDatasetEnvSpecsAreNeverExecuted:
    """A dataset names its evaluation environment; only names ``make_env`` knows (registered
    gymnasium ids with their registered code, suite prefixes) are built. A stored
    ``entry_point`` such as ``os:system`` is refused with a ``DatasetError`` pointing at
    ``--eval-env``, which still works."""

    @staticmethod
    def _evil_spec(marker: Path, **kw) -> gym.envs.registration.EnvSpec:
        fields = {"id": "Innocent-v0", "entry_point": "os:system", "kwargs": {"command": f"touch {marker}"}}
        fields.update(kw)
        return gym.envs.registration.EnvSpec(**fields)

    @staticmethod
    def _dataset(spec, n: int = 20) -> OfflineDataset:
        rng = np.random.default_rng(0)
        obs = rng.normal(size=(n + 1, 3)).astype(np.float32)
        return OfflineDataset(obs[:-1], rng.uniform(-2, 2, (n, 1)), rng.normal(size=n), obs[1:], np.zeros(n),
                              np.zeros(n), name="crafted", source="minari", env_spec=spec)

    def test_the_spec_would_run_under_gym_make(self, marker):
        """Sanity: ``gym.make(spec)`` (what the previous code did) runs the payload."""
        with pytest.raises(TypeError, match="must inherit from the gymnasium.Env"):  # os.system returned an int
            gym.make(self._evil_spec(marker))
        assert marker.exists()
        marker.unlink()

    @pytest.mark.parametrize("spec_fields", [
        {},                                                             # unregistered id
        {"id": "Pendulum-v1"},                                          # registered id, other entry point
        {"id": "os:system"},                                            # module-import syntax
        {"id": "Pendulum-v1", "entry_point": "gymnasium.envs.classic_control.pendulum:PendulumEnv",
         "kwargs": {}, "additional_wrappers": (gym.envs.registration.WrapperSpec("W", "os:system", {}),)},
    ])
    def test_stored_entry_points_are_refused(self, marker, spec_fields):
        ds = self._dataset(self._evil_spec(marker, **spec_fields))
        with pytest.raises(DatasetError, match="--eval-env"):
            ds.make_env(0)

    def test_a_registered_spec_is_built_by_id(self):
        spec = gym.spec("Pendulum-v1")
        env = self._dataset(spec).make_env(0)
        assert env.spec.id == "Pendulum-v1" and env.spec.max_episode_steps == 200
        env.close()

    def test_explicit_eval_env_overrides_the_stored_spec(self, marker):
        ds = dataclasses.replace(self._dataset(self._evil_spec(marker)), env_id="Pendulum-v1")
        env = ds.make_env(0)
        assert env.spec.id == "Pendulum-v1"
        env.close()

    def _crafted_minari(self, tmp_path: Path, marker: Path, drop_spaces: bool = False) -> str:
        from minari.storage.datasets_root_dir import get_dataset_path

        from integrations.make_dataset import MakeDatasetConfig, make_dataset

        dataset_id = "ace/crafted/evil-v0"
        make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=60, seed=0, minari_id=dataset_id,
                                       d4rl_path="none", ref_min=-1500.0, ref_max=-150.0, progress=False))
        meta_path = Path(get_dataset_path(dataset_id)) / "data" / "metadata.json"
        meta = json.loads(meta_path.read_text())
        evil = self._evil_spec(marker).to_json()
        meta["env_spec"], meta["eval_env_spec"] = evil, evil
        meta.pop("ace_plug_env", None)
        if drop_spaces:
            meta.pop("observation_space")
        meta_path.write_text(json.dumps(meta))
        return dataset_id

    def test_crafted_minari_dataset_is_refused_through_cql(self, tmp_path, minari_root, marker):
        from integrations.cql_ace import CQLConfig, train

        dataset_id = self._crafted_minari(tmp_path, marker)
        ds = load_minari(dataset_id)  # loading the data is fine...
        assert ds.env_spec.entry_point == "os:system" and len(ds) == 60
        with pytest.raises(DatasetError, match="never builds an environment from an entry_point"):
            ds.make_env(0)  # ...building its environment is not
        cfg = CQLConfig(env=dataset_id, total_steps=2, hidden=8, layers=1, batch_size=4, eval_every=2,
                        eval_episodes=1, out=str(tmp_path / "cql"), progress=False, device="cpu")
        with pytest.raises(DatasetError, match="--eval-env"):
            train(cfg)
        summary = train(dataclasses.replace(cfg, eval_env="Pendulum-v1"))  # the explicit environment works
        assert summary["step"] == 2

    def test_minari_metadata_without_spaces_is_refused_before_minari_builds_the_spec(self, tmp_path, minari_root,
                                                                                        marker):
        dataset_id = self._crafted_minari(tmp_path, marker, drop_spaces=True)
        with pytest.raises(DatasetError, match="lacks \\['observation_space'\\]"):
            load_dataset(dataset_id)
