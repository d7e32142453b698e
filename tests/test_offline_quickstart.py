"""What a newcomer meets offline: ``python integrations/cql_ace.py`` with no arguments runs
on the built-in ``random:HalfCheetah-v5`` dataset with only the ``[agents]`` extra (neither
Minari nor h5py), says what it chose and records it in ``config.json``; a missing extra or a
missing Minari dataset ends in one line naming the extra or the ``make_dataset.py`` command
that makes that very id; and the offline loop gives the online loop's short-run notes."""

from __future__ import annotations

import json
import shlex
import sys
import typing
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from integrations import cql_ace
from integrations.common import datasets
from integrations.common.config import parse_config
from integrations.common.datasets import (
    D4RL_KEYS,
    DEFAULT_DATASET,
    MAKE_DATASET_KINDS,
    load_dataset,
    made_dataset_id,
    make_dataset_command,
    random_dataset,
)
from integrations.cql_ace import QUICKSTART, CQLConfig, cli_config, train
from integrations.make_dataset import MakeDatasetConfig, _targets, make_dataset

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[1]

#: QUICKSTART at test size (same code path, fewer steps): 30 gradient steps, resets at 10, 20, 30.
TINY_QUICKSTART = {
    **QUICKSTART, "total_steps": 30, "hidden": 16, "batch_size": 16, "eval_every": 15, "eval_episodes": 1,
    "log_every": 10, "checkpoint_every": 30, "causal_sample_size": 200, "reset_interval": 10, "reset_start": 10,
    "progress": False,  # threads: the default, auto
}


@pytest.fixture()
def cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("ACE_PLUG_CACHE_DIR", str(root))
    return root / "datasets"


def _without(monkeypatch, *modules: str) -> None:
    """Make ``import <module>`` fail as on a machine without it (the [offline] extra)."""
    for name in modules:
        for loaded in [m for m in sys.modules if m == name or m.startswith(name + ".")]:
            monkeypatch.delitem(sys.modules, loaded)
        monkeypatch.setitem(sys.modules, name, None)


def test_no_arguments_trains_on_the_builtin_dataset_without_the_offline_extra(tmp_path, cache, monkeypatch, capsys):
    _without(monkeypatch, "minari", "h5py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cql_ace, "QUICKSTART", TINY_QUICKSTART)
    monkeypatch.setattr(datasets.making, "RANDOM_DATASET_STEPS", 1_500)  # where random_dataset reads it
    summary = cql_ace.main([])  # no flag at all: the default path
    out, err = capsys.readouterr()
    assert "finished cql-ace on random:HalfCheetah-v5 at gradient step 30" in out
    ds = summary["dataset"]
    assert ds.name == DEFAULT_DATASET == "random:HalfCheetah-v5" and len(ds) == 1_500 and ds.env_id == "HalfCheetah-v5"
    assert summary["step"] == 30 and summary["agent"].updates == 30
    run = tmp_path / "runs" / "cql_ace"  # CQLConfig's default --out
    config = json.loads((run / "config.json").read_text())
    assert config["env"] == DEFAULT_DATASET and config["total_steps"] == 30 and config["hidden"] == 16
    assert config["algo"] == "cql-ace" and config["policy_lr"] == 3e-5  # the rest: CQLConfig's defaults
    assert config["quickstart"] == TINY_QUICKSTART
    assert config["threads"] == "auto" and config["resolved"]["threads"] == 1  # --threads auto, sized by the config
    rec = config["dataset"]
    assert rec["made_here"] is True and rec["transitions"] == 1_500 and rec["env"] == "HalfCheetah-v5"
    assert rec["recipe"]["env"] == "HalfCheetah-v5" and rec["recipe"]["steps"] == 1_500 and rec["recipe"]["seed"] == 0
    assert Path(rec["file"]) == cache / "HalfCheetah-v5-random-1500-seed0.npz" and Path(rec["file"]).is_file()
    assert rec["ref_min_score"] == pytest.approx(-280.178953)  # D4RL's HalfCheetah references: a normalised score
    assert np.isfinite(summary["last_eval"]["normalized_score"])
    # said at the start: what the default chose, and the dataset made
    assert "threads: 1 (auto: networks 16 wide" in err
    assert "no --env given: the quick start, cql-ace on random:HalfCheetah-v5" in err
    assert "--total-steps 30" in err and "--reset-interval 10" in err
    assert "dataset random:HalfCheetah-v5: made 1500 random-action transitions of HalfCheetah-v5 (seed 0)" in err
    assert "note:" not in err and summary["notes"] == []  # 30 steps fit a fit and three resets
    assert [e.update for e in summary["agent"].ace.ace_reset.history if e.reset] == [10, 20, 30]
    # a second run loads the cached file: the same data
    again = load_dataset(DEFAULT_DATASET)
    assert again.provenance["made_here"] is False
    for key in D4RL_KEYS:
        np.testing.assert_array_equal(getattr(again, key), getattr(ds, key), err_msg=key)


def test_the_command_line_fills_in_quickstart_only_without_env():
    cfg, filled = cli_config([])
    assert cfg.env == DEFAULT_DATASET and filled == QUICKSTART
    for key, value in QUICKSTART.items():
        assert getattr(cfg, key) == value, key
    assert cfg.total_steps == 2_000 and cfg.hidden == 64 and cfg.reset_interval <= cfg.total_steps  # a reset shows
    cfg, filled = cli_config(["--hidden", "32", "--total-steps", "500"])  # flags given win
    assert (cfg.hidden, cfg.total_steps, cfg.batch_size) == (32, 500, 128) and "hidden" not in filled
    cfg, filled = cli_config(["--env", "data.npz"])  # a dataset given: CORL's defaults, nothing filled in
    assert filled == {} and cfg == CQLConfig(env="data.npz")
    assert (cfg.total_steps, cfg.hidden, cfg.layers, cfg.batch_size) == (1_000_000, 256, 3, 256)
    assert CQLConfig().total_steps == 1_000_000  # Python callers keep the defaults


def test_a_minari_id_without_minari_ends_in_one_line_naming_the_offline_extra(tmp_path, monkeypatch, capsys):
    _without(monkeypatch, "minari")
    with pytest.raises(SystemExit) as exit_:
        cql_ace.main(["--env", "ace/halfcheetah/policy-v0", "--out", str(tmp_path / "run"), "--no-progress"])
    message = exit_.value.code
    assert isinstance(message, str) and "\n" not in message, message
    assert message.startswith("cql_ace.py: error: loading the Minari dataset 'ace/halfcheetah/policy-v0'")
    assert "pip install -e '.[offline]'" in message and "pip install minari`" not in message
    assert not (tmp_path / "run").exists()
    with pytest.raises(ImportError, match=r"the \[offline\] extra installs: pip install -e '\.\[offline\]'"):
        load_dataset("ace/halfcheetah/policy-v0")


def test_an_hdf5_file_without_h5py_ends_in_one_line_naming_the_offline_extra(tmp_path, monkeypatch):
    _without(monkeypatch, "h5py")
    path = tmp_path / "data.hdf5"
    path.write_bytes(b"not read")
    with pytest.raises(SystemExit) as exit_:
        cql_ace.main(["--env", str(path), "--out", str(tmp_path / "run")])
    message = exit_.value.code
    assert isinstance(message, str) and "\n" not in message and "h5py" in message
    assert "pip install -e '.[offline]'" in message and ".npz files need nothing more" in message


@pytest.mark.parametrize("dataset_id", ["ace/halfcheetah/policy-v0", "ace/halfcheetah/random-v0",
                                        "ace/halfcheetah/medium-v0", "ace/hopper/mixed-v0"])
def test_a_missing_minari_dataset_names_the_make_dataset_command_that_writes_that_id(tmp_path, monkeypatch,
                                                                                      dataset_id):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    with pytest.raises(SystemExit) as exit_:
        cql_ace.main(["--env", dataset_id, "--out", str(tmp_path / "run")])
    message = exit_.value.code
    assert isinstance(message, str) and "\n" not in message and f"no Minari dataset {dataset_id!r}" in message
    command = make_dataset_command(dataset_id)
    assert f"Make it with `{command}`" in message and f"leave --env out for {DEFAULT_DATASET}" in message
    argv = shlex.split(command)
    assert argv[:2] == ["python", "integrations/make_dataset.py"]
    made = parse_config(MakeDatasetConfig, argv[2:])
    assert _targets(made)[0] == dataset_id  # the command writes exactly the id asked for
    assert made.env == {"halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5"}[dataset_id.split("/")[1]]


def test_make_dataset_defaults_and_the_cql_hint_agree():
    default = MakeDatasetConfig()
    assert made_dataset_id(default.env, default.kind) == "ace/halfcheetah/policy-v0"
    assert make_dataset_command("ace/halfcheetah/policy-v0") == ("python integrations/make_dataset.py --env HalfCheetah-v5 "
                                                                 "--kind policy")
    assert typing.get_args(typing.get_type_hints(MakeDatasetConfig)["kind"]) == MAKE_DATASET_KINDS


def test_the_builtin_dataset_is_what_make_dataset_writes_and_is_remade_when_unreadable(tmp_path, cache, capsys):
    lines: list[str] = []
    made = random_dataset("Pendulum-v1", steps=300, say=lines.append)
    assert made.provenance["made_here"] and lines[0].startswith("dataset random:Pendulum-v1: made 300 random-action")
    # the make_dataset.py command it names writes the same arrays
    argv = shlex.split(made.provenance["same_as"])
    other = tmp_path / "other.npz"
    argv[argv.index("--d4rl-path") + 1] = str(other)
    make_dataset(replace(parse_config(MakeDatasetConfig, argv[2:]), progress=False))
    written = load_dataset(other)
    for key in D4RL_KEYS:
        np.testing.assert_array_equal(getattr(written, key), getattr(made, key), err_msg=key)
    # cached: loaded, not made again; an unreadable cache file is made again
    cached = random_dataset("Pendulum-v1", steps=300, say=lines.append)
    assert not cached.provenance["made_here"] and "loaded from the cache" in lines[1]
    Path(made.provenance["file"]).write_bytes(b"truncated")
    remade = random_dataset("Pendulum-v1", steps=300, say=lines.append)
    assert remade.provenance["made_here"] and "could not be read" in remade.provenance["remade_because"]
    np.testing.assert_array_equal(remade.rewards, made.rewards)
    assert not list(cache.glob("*.tmp.npz"))  # written atomically: no leftovers


def test_make_dataset_without_the_offline_extra_writes_npz_and_refuses_explicit_minari_early(tmp_path, monkeypatch,
                                                                                             capsys):
    _without(monkeypatch, "minari", "h5py")
    monkeypatch.chdir(tmp_path)
    out = make_dataset(MakeDatasetConfig(env="Pendulum-v1", kind="random", steps=200, progress=False))
    assert out["minari_id"] is None and out["d4rl_path"] == "datasets/pendulum-random.npz"
    assert (tmp_path / "datasets" / "pendulum-random.npz").is_file()
    err = capsys.readouterr().err
    assert "note: Minari is not installed (pip install -e '.[offline]'): the Minari dataset ace/pendulum/random-v0 is skipped" in err
    from integrations.make_dataset import main

    with pytest.raises(SystemExit) as exit_:
        main(["--env", "Pendulum-v1", "--kind", "random", "--steps", "200", "--minari-id", "ace/p/random-v0",
              "--d4rl-path", str(tmp_path / "x.npz"), "--no-progress"])
    message = exit_.value.code
    assert isinstance(message, str) and "\n" not in message and "pip install -e '.[offline]'" in message
    assert not (tmp_path / "x.npz").exists()  # refused before collecting


# ------------------------------------------------------------------------ short-run notes
@pytest.fixture
def data_path(pendulum_dataset: Path) -> Path:
    """The shared small random Pendulum dataset (tests/conftest.py)."""
    return pendulum_dataset


def _tiny(tmp_path: Path, data: Path, **kw) -> CQLConfig:
    base = CQLConfig(env=str(data), total_steps=40, hidden=16, layers=2, batch_size=16, eval_every=40,
                     eval_episodes=1, checkpoint_every=40, log_every=10, out=str(tmp_path / "run"), progress=False,
                     device="cpu", causal_sample_size=300, reset_interval=15, reset_start=10)
    return replace(base, **kw)


def test_an_offline_run_too_short_for_a_reset_says_so_at_start_and_end(tmp_path, data_path, capsys):
    summary = train(_tiny(tmp_path, data_path, reset_interval=100))  # D_c (300) > steps (40): fitted on the data anyway
    err = capsys.readouterr().err
    assert ("note: no soft reset can happen: the first is due at policy update 100 (--reset-interval 100, "
            "--reset-start 10) and the run makes at most 40") in err
    assert "no causal fit can happen" not in err  # the offline fit needs no D_c to fill
    assert summary["notes"] == ["no soft reset happened: the first is due at policy update 100, the run made 40"]
    assert summary["agent"].ace.history["fits"]  # it did fit
    # the command line prints the end note with the summary
    cql_ace.main(["--env", str(data_path), "--total-steps", "12", "--hidden", "16", "--layers", "2", "--batch-size",
                  "16", "--eval-every", "12", "--eval-episodes", "1", "--causal-sample-size", "300", "--no-progress",
                  "--out", str(tmp_path / "cli"), "--reset-interval", "20", "--reset-start", "20", "--threads", "1"])
    out, err = capsys.readouterr()
    assert "note: no soft reset can happen: the first is due at policy update 20" in err
    assert "no soft reset happened: the first is due at policy update 20, the run made 12" in out


def test_an_offline_run_that_resets_gives_no_notes_and_plain_cql_none_either(tmp_path, data_path, capsys):
    summary = train(_tiny(tmp_path, data_path))  # resets at 15 and 30
    assert summary["notes"] == [] and "note:" not in capsys.readouterr().err
    plain = train(_tiny(tmp_path, data_path, algo="cql", total_steps=5, eval_every=5, out=str(tmp_path / "cql")))
    assert plain["notes"] == [] and "note:" not in capsys.readouterr().err  # no reset asked for: nothing to miss


def test_the_docs_give_the_quickstart_settings():
    page = (ROOT / "docs" / "integrations" / "cql.md").read_text(encoding="utf-8")
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in QUICKSTART.items())
    assert flags in page
    assert "```bash\npython integrations/cql_ace.py\n" in page
