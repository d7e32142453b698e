"""The built wheel, installed (not editable) into a fresh virtual environment, runs the agents.

One module-scoped build: the checkout is copied to a temporary folder (so a stale ``build/``
of the checkout cannot leak into the wheel), ``python -m build --wheel --no-isolation`` builds
it, ``python -m venv --without-pip`` makes an environment whose only link to this one is a
``.pth`` line naming this environment's site-packages (the dependencies, nothing downloaded;
a plain path line, so this environment's editable-install finder is not run), and pip
installs the wheel into it with ``--no-deps --no-index``. Every command then runs from a
folder outside the checkout, without ``PYTHONPATH``, and the test asserts that the
``ace_plug`` and ``integrations`` it imported are the venv's copies.
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import re
import shutil
import site
import subprocess
import sys
import types
import zipfile
from dataclasses import dataclass
from pathlib import Path

import pytest

import ace_plug
from integrations import cli
from integrations.cli import COMMANDS
from integrations.common.config import build_parser

ROOT = Path(__file__).resolve().parent.parent

#: Console command -> (module, config class) whose every flag its ``--help`` must name.
AGENT_CONFIGS = {
    "ace-sac": ("integrations.sac_ace", "SACConfig"),
    "ace-redq": ("integrations.redq_ace", "REDQConfig"),
    "ace-bac": ("integrations.bac_ace", "BACConfig"),
    "ace-td3": ("integrations.td3_ace", "TD3Config"),
    "ace-drm": ("integrations.drm_ace", "DrMConfig"),
    "ace-cql": ("integrations.cql_ace", "CQLConfig"),
    "ace-make-dataset": ("integrations.make_dataset", "MakeDatasetConfig"),
}
#: The other commands: options their ``--help`` must name (their parsers are argparse's own).
OTHER_FLAGS = {
    "ace-study": ("--algos", "--envs", "--seeds", "--spec", "--backend", "--population", "--report-only"),
    "ace-report": ("out", "--results", "--ref", "--compare", "--reps"),
    "ace-plot": ("run_dir", "--out", "--title"),
}

#: Run inside the venv: every console command's entry point called on ``--help`` (one process,
#: so torch is imported once), the study's dry run, and where the imports came from.
PROBE = r"""
import contextlib, io, json, sys
from importlib.metadata import distribution, version
import ace_plug, integrations
out = {"help": {}, "ace_plug": ace_plug.__file__, "integrations": integrations.__file__,
       "version": ace_plug.__version__, "metadata_version": version("ace-plug")}
eps = [ep for ep in distribution("ace-plug").entry_points if ep.group == "console_scripts"]
out["entry_points"] = {ep.name: ep.value for ep in eps}
for ep in eps:
    buf = io.StringIO()
    sys.argv[0] = ep.name  # as in the installer's script, whose name argparse shows
    with contextlib.redirect_stdout(buf):
        try:
            ep.load()(["--help"])
            code = "returned"
        except SystemExit as exc:
            code = exc.code
    out["help"][ep.name] = [code, buf.getvalue()]
from integrations.study import main
buf = io.StringIO()
with contextlib.redirect_stdout(buf):
    code = main(["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--total-steps", "200", "--dry-run"])
out["study_dry_run"] = [code, buf.getvalue()]
print("PROBE" + json.dumps(out))
"""

#: A tiny ACE run: 200 steps of 50-step episodes, an evaluation every 100 steps.
TINY_RUN = ("--env", "Pendulum-v1", "--algo", "ace", "--total-steps", "200", "--max-episode-steps", "50",
            "--learning-starts", "100", "--hidden", "32", "--batch-size", "32", "--causal-sample-size", "100",
            "--causal-interval", "100", "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "200",
            "--no-progress", "--threads", "1", "--device", "cpu", "--out", "run")


@dataclass
class Installed:
    wheel: Path
    venv: Path
    site_packages: Path
    outside: Path  # a working folder outside the checkout
    env: dict[str, str]

    def bin(self, name: str) -> Path:
        return self.venv / "bin" / name


def _ignore(folder: str, names: list[str]) -> set[str]:
    skip = {".git", ".venv", "venv", "build", "dist", "runs", "_runs", "__pycache__", ".pytest_cache",
            ".mypy_cache", ".ruff_cache"}
    if Path(folder).resolve() == ROOT.resolve():
        skip.add("datasets")  # a checkout's data folder, not the package integrations/common/datasets
    return {n for n in names if n in skip or n.endswith(".egg-info")}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    tmp = tmp_path_factory.mktemp("package")
    src, dist, venv = tmp / "src", tmp / "dist", tmp / "venv"
    shutil.copytree(ROOT, src, ignore=_ignore)
    subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist), str(src)],
                   check=True, capture_output=True, text=True)
    (wheel,) = dist.glob("ace_plug-*.whl")
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    purelib = subprocess.run([str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    # installed before the .pth exists, from outside the checkout (whose ace_plug.egg-info a build
    # may have left): pip would otherwise see this environment's ace-plug as installed and skip it
    subprocess.run([sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), "install", "--no-deps",
                    "--no-index", "--quiet", str(wheel)], check=True, capture_output=True, text=True, env=env, cwd=tmp)
    deps = dict.fromkeys(p for p in site.getsitepackages() if Path(p).is_dir())
    (Path(purelib) / "_ace_plug_test_deps.pth").write_text("".join(f"{p}\n" for p in deps))
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    outside = tmp / "work"
    outside.mkdir()
    return Installed(wheel, venv, Path(purelib), outside, env)


def test_commands_return_an_exit_status(monkeypatch: pytest.MonkeyPatch) -> None:
    """The installer's script does ``sys.exit(command())``: an agent's summary dict must become
    0 (``sys.exit(dict)`` prints it and exits 1), the study's int status must pass through."""
    # every command's module exists (not imported here)
    for command, (module, _) in cli.COMMANDS.items():
        assert importlib.util.find_spec(module) is not None, (command, module)
    seen: list[list[str]] = []
    results = iter([{"step": 200, "out": "run"}, 1, None, 0])
    fake = types.ModuleType("fake_agent")
    fake.main = lambda argv: (seen.append(argv), next(results))[1]  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_agent", fake)
    monkeypatch.setitem(COMMANDS, "ace-td3", ("fake_agent", "main"))
    monkeypatch.setattr(sys, "argv", ["/venv/bin/ace-td3"])  # how the installer's script starts main()
    assert [cli.main(["--seed", "3"]) for _ in range(4)] == [0, 1, 0, 0]
    assert seen == [["--seed", "3"]] * 4
    monkeypatch.setattr(sys, "argv", ["/venv/bin/ace-renamed"])
    with pytest.raises(SystemExit, match="runs a console command .*ace-td3.*started as '/venv/bin/ace-renamed'"):
        cli.main([])


@pytest.mark.slow
def test_wheel_holds_the_packages_and_nothing_else(installed: Installed) -> None:
    names = set(zipfile.ZipFile(installed.wheel).namelist())
    sources = {p.relative_to(ROOT).as_posix() for pkg in ("ace_plug", "integrations") for p in (ROOT / pkg).rglob("*")
               if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".pyc"}
    assert "ace_plug/py.typed" in sources and "integrations/cli.py" in sources
    assert sources - names == set(), "files of the packages missing from the wheel"
    dist_info = {n for n in names if n.split("/")[0].endswith(".dist-info")}
    assert names - dist_info == sources, "the wheel holds files from outside ace_plug/ and integrations/"
    meta = next(n for n in dist_info if n.endswith("/entry_points.txt"))
    text = zipfile.ZipFile(installed.wheel).read(meta).decode()
    for command in COMMANDS:
        assert f"{command} = integrations.cli:main" in text


@pytest.mark.slow
def test_installed_commands(installed: Installed) -> None:
    # the tiny training run and `python -m integrations.sac_ace --help` run beside the probe
    run = subprocess.Popen([str(installed.bin("ace-sac")), *TINY_RUN], cwd=installed.outside, env=installed.env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    module_help = subprocess.Popen([str(installed.bin("python")), "-m", "integrations.sac_ace", "--help"],
                                   cwd=installed.outside, env=installed.env, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True)
    probe = subprocess.run([str(installed.bin("python")), "-c", PROBE], cwd=installed.outside, env=installed.env,
                           capture_output=True, text=True)
    assert probe.returncode == 0, probe.stderr[-3000:]
    found = json.loads(probe.stdout.split("PROBE", 1)[1])

    # the installed copies were imported, not the checkout's; one version everywhere
    for name in ("ace_plug", "integrations"):
        assert Path(found[name]) == installed.site_packages / name / "__init__.py", found[name]
    assert found["metadata_version"] == found["version"] == ace_plug.__version__
    assert installed.wheel.name == f"ace_plug-{ace_plug.__version__}-py3-none-any.whl"

    # one console command per entry of integrations.cli.COMMANDS, each a script in the venv
    assert found["entry_points"] == {c: "integrations.cli:main" for c in COMMANDS}
    for command in COMMANDS:
        assert installed.bin(command).is_file(), command
    for command, (code, text) in found["help"].items():
        assert code == 0, f"{command} --help: exit {code!r}"
        assert text.startswith(f"usage: {command} "), f"{command} --help: {text[:200]!r}"  # the command run
        if command in AGENT_CONFIGS:
            module, config = AGENT_CONFIGS[command]
            cls = getattr(__import__(module, fromlist=[config]), config)
            flags = {s for a in build_parser(cls)._actions for s in a.option_strings}
        else:
            flags = set(OTHER_FLAGS[command])
        missing = sorted(f for f in flags if not re.search(rf"(?<![\w-]){re.escape(f)}(?![\w-])", text))
        assert not missing, f"{command} --help does not name {missing}"

    # the study, installed, writes under the caller's runs/study (never site-packages), as an
    # absolute path: the agents (and Ray's workers) start in the package's folder
    code, text = found["study_dry_run"]
    assert code == 0
    assert "-m integrations.sac_ace --env Pendulum-v1 --algo sac --seed 0" in text
    assert f"--out {installed.outside.resolve() / 'runs' / 'study'}/" in text
    assert str(installed.site_packages) not in text

    out, _ = module_help.communicate(timeout=300)
    assert module_help.returncode == 0, out[-2000:]
    assert out.startswith("usage: sac_ace.py")
    assert re.search(r"(?<![\w-])--causal-interval(?![\w-])", out)

    out, _ = run.communicate(timeout=300)
    assert run.returncode == 0, out[-3000:]
    with open(installed.outside / "run" / "eval.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["step"]) for r in rows] == [100, 200]
    for r in rows:
        # 50-step episodes; Pendulum's reward per step is in [-(pi^2 + 0.1 * 8^2 + 0.001 * 2^2), 0]
        assert float(r["length_mean"]) == 50.0
        assert -50 * (math.pi**2 + 6.4 + 0.004) <= float(r["return_mean"]) <= 0.0
    config = json.loads((installed.outside / "run" / "config.json").read_text())
    assert config["algo"] == "ace" and config["total_steps"] == 200
    assert (installed.outside / "run" / "checkpoint.pt").is_file()
