"""A user's own environment from the command line (``--gym-packages``): the agents import the
packages named there before building their environments, record them in ``config.json``,
refuse a ``--resume`` that does not name them again (a file never names code to import),
and the study passes its own ``--gym-packages`` to every run (and refuses them in a spec)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
from pathlib import Path

import gymnasium as gym
import pytest

from integrations.common.envs import GymPackageError, UnknownEnvironmentError, import_gym_packages, make_env
from integrations.common.runlog import read_csv
from integrations.sac_ace import SACConfig, main
from tests.user_envs import TINY_FLAGS, EnvPackage

pytestmark = pytest.mark.usefixtures("one_torch_thread")



TINY = TINY_FLAGS


def _run(*argv: str) -> tuple[dict, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        summary = main(list(argv))
    return summary, err.getvalue()


def test_the_agent_trains_on_a_package_env_records_it_and_resume_needs_it_again(tmp_path: Path,
                                                                              env_package: EnvPackage) -> None:
    out = tmp_path / "run"
    with pytest.raises(UnknownEnvironmentError, match="--gym-packages"):  # not imported: an unknown id, said how
        make_env(env_package.tiny, 0)
    summary, err = _run("--env", env_package.tiny, "--gym-packages", env_package.name, "--total-steps", "100",
                        "--eval-every", "50", "--checkpoint-every", "50", "--out", str(out), *TINY)
    assert f"gym packages: imported {env_package.name} (registered {env_package.no_render}, {env_package.tiny})" in err
    assert summary["step"] == 100 and summary["last_eval"]["length_mean"] == 50.0  # the package's 50-step episodes
    assert [int(r["step"]) for r in read_csv(out / "eval.csv")] == [50, 100]
    assert json.loads((out / "config.json").read_text())["gym_packages"] == [env_package.name]

    # --resume without the package: refused before anything is built, naming the package and the flag
    before = (out / "eval.csv").read_text()
    with pytest.raises(ValueError, match=rf"--gym-packages {env_package.name} \(.*config.json\).*Pass --gym-packages "
                                         rf"{env_package.name}"):
        _run("--env", env_package.tiny, "--total-steps", "150", "--eval-every", "50", "--out", str(out), "--resume",
             *TINY)
    assert (out / "eval.csv").read_text() == before
    # with it: the run goes on from its checkpoint
    summary, _ = _run("--env", env_package.tiny, "--gym-packages", env_package.name, "--total-steps", "150",
                      "--eval-every", "50", "--out", str(out), "--resume", *TINY)
    assert summary["step"] == 150
    assert [int(r["step"]) for r in read_csv(out / "eval.csv")] == [50, 100, 150]
    assert env_package.imports() == [str(os.getpid())]  # imported once, by this process


def test_files_never_name_a_module_to_import(tmp_path: Path, env_package: EnvPackage) -> None:
    # gymnasium's "module:EnvId" form is refused and imports nothing
    with pytest.raises(UnknownEnvironmentError, match=rf"never name a module to import.*--gym-packages "
                                                       rf"{env_package.name} --env Tiny-v0"):
        make_env(f"{env_package.name}:Tiny-v0", 0)
    assert env_package.name not in sys.modules and env_package.imports() == []
    # a run folder whose config.json names the package: --resume refuses, and does not import it
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"not read: the check comes first")
    (out / "config.json").write_text(json.dumps({"env": env_package.tiny, "gym_packages": [env_package.name]}))
    with pytest.raises(ValueError, match=f"does not import {env_package.name}"):
        _run("--env", env_package.tiny, "--total-steps", "100", "--out", str(out), "--resume", *TINY)
    assert env_package.name not in sys.modules and env_package.imports() == []
    assert env_package.tiny not in gym.registry


def test_package_names_are_module_names_and_a_missing_one_is_named() -> None:
    for bad in ("./mypkg.py", "mypkg:Env-v0", "my-pkg", ""):
        with pytest.raises(ValueError, match="is not a module name"):
            SACConfig(gym_packages=(bad,))
    with pytest.raises(TypeError, match="gym_packages must be a sequence of strings"):
        SACConfig(gym_packages="mypkg")
    assert SACConfig(gym_packages=["a", "b.c"]).gym_packages == ("a", "b.c")  # a list becomes a tuple
    with pytest.raises(GymPackageError, match=r"--gym-packages acetest_not_installed_x: cannot import it \("
                                              r"ModuleNotFoundError"):
        import_gym_packages(["acetest_not_installed_x"])
    assert import_gym_packages(["json"]) == {}  # imported before: nothing new to say


def test_the_flag_takes_several_packages_and_tells_in_help(capsys: pytest.CaptureFixture[str]) -> None:
    from integrations.common.config import parse_config

    cfg = parse_config(SACConfig, ["--gym-packages", "a", "b.envs", "--seed", "3"])
    assert cfg.gym_packages == ("a", "b.envs") and cfg.seed == 3
    assert parse_config(SACConfig, []).gym_packages == ()
    with pytest.raises(SystemExit):
        parse_config(SACConfig, ["--gym-packages", "./a.py"])
    assert "is not a module name" in capsys.readouterr().err


# ------------------------------------------------------------------------------------ study


def test_the_study_passes_its_packages_to_every_run_and_refuses_them_in_a_spec(tmp_path: Path) -> None:
    import integrations.study as S

    args, rest = S.parse_args(["--algos", "sac", "--envs", "mypkg/MyEnv-v0", "--seeds", "0", "1", "--gym-packages",
                               "mypkg", "other.envs", "--out", str(tmp_path), "--hidden", "16"])
    study = S.build_study(args, rest)
    assert study.gym_packages == ["mypkg", "other.envs"]
    for run in S.plan_runs(study):
        argv = list(run.argv)
        i = argv.index("--gym-packages")
        assert argv[i + 1:i + 3] == ["mypkg", "other.envs"] and argv[i + 3].startswith("--")
        assert run.command()[-1] == "--resume"  # a rerun resumes with the same packages
    # without the option, the argv (which finished runs' markers hold) is unchanged
    args, rest = S.parse_args(["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--out", str(tmp_path)])
    assert "--gym-packages" not in S.plan_runs(S.build_study(args, rest))[0].argv
    # a spec's flags cannot name packages to import
    spec = tmp_path / "spec.toml"
    spec.write_text('algos = ["sac"]\nenvs = ["Pendulum-v1"]\nseeds = [0]\nflags = ["--gym-packages", "mypkg"]\n')
    with pytest.raises(SystemExit, match="a file never names packages to import"):
        S.main(["--spec", str(spec), "--out", str(tmp_path / "s"), "--dry-run"])
    # a package the driver cannot import stops the study before any run
    with pytest.raises(SystemExit, match="cannot import it"):
        S.main(["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--out", str(tmp_path / "t"),
                "--gym-packages", "acetest_not_installed_x", "--dry-run"])


@pytest.mark.slow
def test_a_local_study_on_a_package_env(tmp_path: Path, env_package: EnvPackage) -> None:
    import integrations.study as S

    argv = ["--algos", "sac", "--envs", env_package.tiny, "--seeds", "0", "--total-steps", "100", "--eval-every", "50",
            "--gym-packages", env_package.name, "--out", str(tmp_path / "study"), *TINY[:6],
            "--learning-starts", "40", "--causal-sample-size", "40", "--causal-interval", "50"]
    assert S.main(argv) == 0
    runs = S.plan_runs(S.build_study(*S.parse_args(argv)))
    assert len(runs) == 1 and (runs[0].out / S.DONE).is_file()
    assert [int(r["step"]) for r in read_csv(runs[0].out / "eval.csv")] == [50, 100]
    assert json.loads((runs[0].out / "config.json").read_text())["gym_packages"] == [env_package.name]
    pids = env_package.imports()
    assert len(pids) == 2 and pids[0] == str(os.getpid()) and pids[1] != pids[0]  # the driver, then the run


def test_cql_trains_on_a_random_dataset_of_a_package_env(tmp_path: Path, env_package: EnvPackage,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """Offline too: ``--gym-packages`` imports the package before the dataset is made
    (``random:<its id>``) and the evaluation env built; ``--resume`` needs it again."""
    from integrations import cql_ace
    from integrations.common import datasets

    monkeypatch.setenv("ACE_PLUG_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(datasets.making, "RANDOM_DATASET_STEPS", 300)  # where random_dataset reads it
    out = tmp_path / "cql"
    flags = ["--env", f"random:{env_package.tiny}", "--hidden", "16", "--batch-size", "16", "--eval-episodes", "1",
             "--eval-every", "20", "--checkpoint-every", "20", "--log-every", "10", "--causal-sample-size", "100",
             "--no-progress", "--device", "cpu", "--out", str(out)]
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        summary = cql_ace.main([*flags, "--gym-packages", env_package.name, "--total-steps", "20"])
    assert f"gym packages: imported {env_package.name}" in err.getvalue()
    assert summary["step"] == 20 and summary["last_eval"]["length_mean"] == 50.0  # evaluated in the package's env
    assert json.loads((out / "config.json").read_text())["gym_packages"] == [env_package.name]
    with pytest.raises(ValueError, match=rf"Pass --gym-packages {env_package.name}"):
        cql_ace.main([*flags, "--total-steps", "40", "--resume"])
