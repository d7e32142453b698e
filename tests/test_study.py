"""The study command (integrations/study/): planning, skip and resume, the Ray backend
against the local one, a killed Ray run, the Optuna search and the paper's spec."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from integrations import registry
from integrations import study as S
from integrations.study import local, storage
from integrations.study import ray as ray_backend

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "benchmarks" / "specs" / "paper_grid.toml"
#: A few hundred steps of a 16-unit agent: seconds of training, most of a run is imports.
TINY = ["--learning-starts", "100", "--hidden", "16", "--batch-size", "32", "--causal-sample-size", "100",
        "--causal-interval", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--buffer-size", "1000",
        "--device", "cpu", "--causal-sync"]


def _study(tmp_path: Path, **kw) -> S.Study:
    base = dict(algos=["ace", "sac"], envs=["Pendulum-v1", "metaworld/reach"], seeds=[0, 1], total_steps=300,
                eval_every=100, root=tmp_path)
    return S.Study(**{**base, **kw})


# ----------------------------------------------------------------------------- agents and planning


def test_algo_table_comes_from_the_agents_own_tables():
    from integrations import bac_ace, drm_ace, redq_ace, sac_ace

    table = registry.algo_table()
    for module, algos in ((sac_ace, sac_ace.VARIANTS), (redq_ace, redq_ace.ALGOS), (bac_ace, bac_ace.ALGOS),
                          (drm_ace, drm_ace.ALGOS)):
        for algo in algos:
            assert table[algo].module == module.__name__
    assert {"ace", "causal-sac", "sac-reset", "sac"} <= set(table)
    with pytest.raises(SystemExit, match="unknown --algos entry 'acee'"):
        S.agent_of("acee")


def test_plan_is_seed_major_with_the_run_layout(tmp_path):
    runs = S.plan_runs(_study(tmp_path, flags=["--hidden", "16"]))
    assert [(r.seed, r.env, r.algo) for r in runs] == [
        (0, "Pendulum-v1", "ace"), (0, "Pendulum-v1", "sac"), (0, "metaworld/reach", "ace"),
        (0, "metaworld/reach", "sac"), (1, "Pendulum-v1", "ace"), (1, "Pendulum-v1", "sac"),
        (1, "metaworld/reach", "ace"), (1, "metaworld/reach", "sac")]
    r = runs[2]
    assert r.out == tmp_path / "metaworld-reach" / "ace" / "seed_0" and r.rel == "metaworld-reach/ace/seed_0"
    assert r.argv == ("--env", "metaworld/reach", "--algo", "ace", "--seed", "0", "--total-steps", "300",
                      "--eval-every", "100", "--out", str(r.out), "--threads", "1", "--no-progress", "--hidden", "16")
    assert r.command("py") == ["py", "-m", "integrations.sac_ace", *r.argv, "--resume"]


def test_spec_budgets_per_env_and_the_command_line_wins(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('algos = ["sac"]\nenvs = ["Pendulum-v1", "Hopper-v5"]\nseeds = [4]\ntotal_steps = 1000\n'
                    'eval_every = 50\nflags = ["--hidden", "32"]\n'
                    '[env."Hopper-v5"]\ntotal_steps = 3000\nflags = ["--batch-size", "64"]\n')
    args, rest = S.parse_args(["--spec", str(spec), "--out", str(tmp_path), "--hidden", "8"])
    study = S.build_study(args, rest)
    runs = {r.env: r for r in S.plan_runs(study)}
    assert [r.seed for r in runs.values()] == [4, 4]
    assert runs["Pendulum-v1"].argv[7] == "1000" and runs["Hopper-v5"].argv[7] == "3000"
    # spec env flags, spec flags, then the command line's (argparse keeps the last value)
    assert runs["Hopper-v5"].argv[-6:] == ("--batch-size", "64", "--hidden", "32", "--hidden", "8")
    args, rest = S.parse_args(["--spec", str(spec), "--total-steps", "7", "--seeds", "1", "2"])
    study = S.build_study(args, rest)
    assert {r.argv[7] for r in S.plan_runs(study)} == {"7"} and study.seeds == [1, 2]
    spec.write_text('algo = ["sac"]\n')
    with pytest.raises(SystemExit, match="unknown keys \\['algo'\\]"):
        S.load_spec(spec)
    spec.write_text('seeds = ["0"]\n')
    with pytest.raises(SystemExit, match="seeds must be a list"):
        S.load_spec(spec)


def test_passthrough_is_checked_for_every_agent_up_front():
    S.check_passthrough(["--hidden", "16"], ["ace", "redq", "drm"])
    for owned in ("--seed", "--threads", "--out"):
        with pytest.raises(SystemExit, match=f"{owned} is set by the study"):
            S.check_passthrough([owned, "3"], ["ace"])
    with pytest.raises(SystemExit):  # argparse: unrecognized arguments
        S.check_passthrough(["--hiden", "16"], ["ace"])
    with pytest.raises(SystemExit):  # REDQ's own flag is not SAC's
        S.check_passthrough(["--utd-ratio", "5"], ["ace", "redq"])
    S.check_passthrough(["--utd-ratio", "5"], ["redq"])


def test_options_that_need_ray_are_refused_on_the_local_backend():
    for bad in (["--address", "auto"], ["--storage", "/x"], ["--search", "optuna", "--space", "eta_max=0.1:0.9"]):
        with pytest.raises(SystemExit):
            S.parse_args(bad)
    with pytest.raises(SystemExit):
        S.parse_args(["--backend", "ray", "--search", "optuna"])  # no --space
    with pytest.raises(SystemExit):
        S.parse_args(["--cpus-per-run", "-1"])


def test_finished_runs_are_skipped_and_others_resume(tmp_path, monkeypatch, capsys):
    runs = S.plan_runs(_study(tmp_path, envs=["Pendulum-v1"], seeds=[0]))
    done, other = runs
    done.out.mkdir(parents=True)
    (done.out / S.DONE).write_text(json.dumps({"argv": list(done.argv)}))
    other.out.mkdir(parents=True)
    (other.out / S.DONE).write_text(json.dumps({"argv": [*other.argv[:-1], "999"]}))  # another command line
    assert done.finished() and not other.finished()
    started = []
    monkeypatch.setattr(local, "execute", lambda run, threads, verbose=True: (started.append(run), (run, 0, 0.0))[1])
    assert S.run_local(runs, jobs=2, threads=1) == []
    assert started == [other] and "2 runs, 1 already finished, 1 to run" in capsys.readouterr().out
    assert other.command()[-1] == "--resume"


def test_eval_tail_reports_each_evaluation_once_across_a_resume(tmp_path):
    path = tmp_path / "eval.csv"
    tail = S.EvalTail(path)
    assert tail.new_rows() == []
    path.write_text("step,return_mean\n100,-5.0\n200,-4.0\n30")  # a torn last line
    assert [r["step"] for r in tail.new_rows()] == [100, 200]
    path.write_text("step,return_mean\n100,-5.0\n")  # a resume from step 100 rewrote the file
    assert tail.new_rows() == []
    path.write_text("step,return_mean\n100,-5.0\n200,-3.5\n300,-3.0\n")
    assert [(r["step"], r["return_mean"]) for r in tail.new_rows()] == [(300, -3.0)]
    assert S.format_eval("x", {"step": 3000.0, "return_mean": 1.25, "success_rate": 0.5}) == \
        "[x] step 3,000: return 1.2, success 0.50"


def test_parse_space_types_and_errors():
    from integrations.sac_ace import SACConfig

    dims = S.parse_space(["causal_temperature=0.3:3:log", "reset-interval=1000:5000", "eta_max=0.3:0.9"], [SACConfig])
    assert [(d.key, d.integer, d.log, d.flag()) for d in dims] == [
        ("causal_temperature", False, True, "--causal-temperature"), ("reset_interval", True, False, "--reset-interval"),
        ("eta_max", False, False, "--eta-max")]
    for bad, msg in (("eta_max=0.9:0.3", "low < high"), ("eta_max=0:1:log", "low > 0"), ("nope=1:2", "no setting"),
                     ("eta_max=1", "expected key=low:high"), ("reset_interval=1.5:9", "integer setting"),
                     ("algo=1:2", "not a number")):
        with pytest.raises(SystemExit, match=msg):
            S.parse_space([bad], [SACConfig])


def test_paper_spec_plans_the_grid():
    data, envs = S.load_spec(SPEC)
    assert data["seeds"] == [0, 1, 2, 3, 4, 5] and data["total_steps"] == 1_000_000
    assert data["flags"][:2] == ["--preset", "authors"] and set(data["algos"]) == {"ace", "causal-sac", "sac-reset", "sac"}
    assert {"Hopper-v5", "Humanoid-v5", "metaworld/pick-place-wall", "dmc/cheetah-run", "AdroitHandDoor-v1",
            "HandManipulateBlock-v1"} <= set(data["envs"])
    assert envs["metaworld/reach"].flags == ("--max-episode-steps", "200")
    from integrations.common.envs.registry import env_suite

    assert {env_suite(e) for e in data["envs"]} == {"mujoco", "metaworld", "dmc", "adroit", "shadow_hand"}
    args, rest = S.parse_args(["--spec", str(SPEC), "--dry-run"])
    runs = S.plan_runs(S.build_study(args, rest))
    assert len(runs) == len(data["envs"]) * 4 * 6
    S.check_passthrough(runs[0].argv[runs[0].argv.index("--no-progress") + 1:], data["algos"])


def test_a_relative_out_becomes_absolute_for_the_agents(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Agents (and Ray workers) start in the package's folder, not the caller's: a relative
    ``--out`` must name the caller's folder in every run's command line."""
    monkeypatch.chdir(tmp_path)
    args, rest = S.parse_args(["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--out", "runs/x",
                               "--dry-run"])
    study = S.build_study(args, rest)
    assert study.root == tmp_path / "runs" / "x"
    (run,) = S.plan_runs(study)
    out = Path(run.argv[run.argv.index("--out") + 1])
    assert out.is_absolute() and out.is_relative_to(tmp_path / "runs" / "x")


# ----------------------------------------------------------------------------- real runs (slow)


def _eval_rows(root: Path) -> dict[str, str]:
    return {str(p.parent.relative_to(root)): p.read_text() for p in sorted(root.glob("*/*/seed_*/eval.csv"))}


def _numbers(path: Path) -> list[dict[str, float]]:
    """eval.csv rows as numbers (a resumed run rewrites its rows as floats: ``100.0``)."""
    from integrations.common.runlog import read_csv

    return [{k: (v if v == v else "nan") for k, v in row.items()} for row in read_csv(path)]


@pytest.mark.slow
def test_spec_smoke_run_on_the_local_backend(tmp_path):
    """The paper's spec with tiny steps and two envs overridden: its --preset authors and the
    Meta-World flags parse, the command line's tiny network wins, the runs finish."""
    argv = ["--spec", str(SPEC), "--envs", "Pendulum-v1", "MountainCarContinuous-v0", "--algos", "sac", "--seeds", "0",
            "--total-steps", "200", "--eval-every", "100", "--out", str(tmp_path), "--jobs", "2", *TINY]
    assert S.main(argv) == 0
    for env in ("Pendulum-v1", "MountainCarContinuous-v0"):
        run = tmp_path / env / "sac" / "seed_0"
        assert (run / S.DONE).is_file()
        config = json.loads((run / "config.json").read_text())
        assert config["preset"] == "authors" and config["hidden"] == 16 and config["layers"] == 3
        assert [line.split(",")[0] for line in (run / "eval.csv").read_text().splitlines()[1:]] == ["100", "200"]


@pytest.mark.slow
def test_ray_backend_equals_local_backend_and_feeds_the_same_report(tmp_path, ray_session):
    # two runs per backend (one agent process each, most of the test's time), side by side. On
    # Pendulum ace and sac return the same numbers (one action dim: w = 1; no reset by step
    # 300), so the two runs differ in seed; seeds 1 and 2, neither the default 0 nor their
    # index: a backend that dropped, swapped or re-numbered a run's --seed gives other numbers
    common = ["--algos", "ace", "--envs", "Pendulum-v1", "--seeds", "1", "2", "--total-steps", "300",
              "--eval-every", "100", *TINY]
    assert S.main([*common, "--out", str(tmp_path / "local"), "--jobs", "2"]) == 0
    assert S.main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--cpus-per-run", "1"]) == 0
    local, remote = _eval_rows(tmp_path / "local"), _eval_rows(tmp_path / "ray")
    assert sorted(local) == ["Pendulum-v1/ace/seed_1", "Pendulum-v1/ace/seed_2"]
    assert local == remote  # seeded, single-threaded runs: the same numbers on both backends
    assert local["Pendulum-v1/ace/seed_1"] != local["Pendulum-v1/ace/seed_2"]  # the two runs are told apart
    for rel in local:
        assert local[rel].count("\n") == 4  # header + steps 100, 200, 300
    report = (tmp_path / "local" / "study.csv").read_text()
    assert report == (tmp_path / "ray" / "study.csv").read_text()
    # a second start skips every finished run
    assert S.main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray"]) == 0
    assert (tmp_path / "ray" / "Pendulum-v1" / "ace" / "seed_1" / "study_stdout.log").read_text().count("\n$ ") == 1


@pytest.mark.slow
def test_killed_ray_worker_is_retried_and_resumes_from_its_checkpoint(tmp_path, ray_session):
    """SIGKILL the Ray worker (its agent process dies with it) after the run's first
    checkpoint: Ray retries the task, the agent resumes, and eval.csv has every evaluation
    once, equal to an uninterrupted local run's."""
    # 500 steps: the kill lands after the first checkpoint (step 100), and evaluations after the
    # resume tell a resumed run from a fresh one
    common = ["--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "--total-steps", "500", "--eval-every",
              "100", *TINY]
    run = tmp_path / "ray" / "Pendulum-v1" / "sac" / "seed_0"
    killed: list[int] = []

    def killer() -> None:
        from integrations.common.checkpoint import load_checkpoint

        deadline = time.time() + 240
        while time.time() < deadline and not killed:
            pid_file, ckpt = run / "study_agent.pid", run / "checkpoint.pt"
            if ckpt.is_file() and pid_file.is_file():
                agent = int(pid_file.read_text())
                worker = int(Path(f"/proc/{agent}/stat").read_text().rsplit(")", 1)[1].split()[1])
                os.kill(worker, signal.SIGKILL)
                time.sleep(1.0)  # the agent dies with its worker; the retry needs seconds to start
                killed.append(int(load_checkpoint(ckpt)["step"]))
            time.sleep(0.05)

    thread = threading.Thread(target=killer)
    thread.start()
    try:
        rc = S.main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--max-retries", "2"])
    finally:
        thread.join()
    assert killed and rc == 0
    k = killed[0]  # the step of the checkpoint the retry resumed from
    assert 100 <= k < 500
    log = (run / "study_stdout.log").read_text()
    assert log.count("\n$ ") == 2  # the first attempt and the retry
    assert f"checkpoint.pt at step {k:,} (" in log.split("\n$ ")[2]  # the retry resumed, not restarted
    resumed = _numbers(run / "eval.csv")
    assert [row["step"] for row in resumed] == list(range(100, 501, 100))  # none lost, none twice
    assert S.main([*common, "--out", str(tmp_path / "local")]) == 0
    local = _numbers(tmp_path / "local" / "Pendulum-v1" / "sac" / "seed_0" / "eval.csv")
    done = [i for i, row in enumerate(local) if row["step"] <= k]
    assert [resumed[i] for i in done] == [local[i] for i in done]  # the first attempt's, kept
    # the retry resumed at step k with a fresh episode (integrations.common.loop) and the saved
    # random states: where k ends one of Pendulum's 200-step episodes, the uninterrupted run starts
    # a fresh episode there too, so the rest repeats it exactly; elsewhere the cut episode makes
    # the later evaluations differ
    if k % 200 == 0:
        assert resumed[len(done):] == local[len(done):]
    else:
        assert resumed[len(done):] != local[len(done):]


@pytest.mark.slow
def test_tiny_optuna_search(tmp_path, ray_session):
    pytest.importorskip("optuna")
    argv = ["--backend", "ray", "--search", "optuna", "--num-samples", "2", "--space", "causal_temperature=0.5:2:log",
            "eta_max=0.3:0.9", "--algos", "ace", "--envs", "Pendulum-v1", "--seeds", "0", "--total-steps", "200",
            "--eval-every", "100", "--out", str(tmp_path), *TINY]
    assert S.main(argv) == 0
    import csv

    rows = list(csv.DictReader(open(tmp_path / "study_search.csv")))
    assert len(rows) == 2 and {r["algo"] for r in rows} == {"ace"}
    for row in rows:
        assert 0.5 <= float(row["causal_temperature"]) <= 2 and 0.3 <= float(row["eta_max"]) <= 0.9
        assert row["error"] == "" and float(row["return_mean"]) < 0 and int(row["step"]) in (100, 200)
    trials = sorted((tmp_path / "search" / "Pendulum-v1" / "ace").iterdir())
    assert len(trials) == 2
    for trial in trials:
        config = json.loads((trial / "config.json").read_text())
        assert any(abs(config["causal_temperature"] - float(r["causal_temperature"])) < 1e-9 for r in rows)


def test_ray_missing_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(SystemExit, match=r"pip install 'ace-plug\[study\]'"):
        ray_backend.import_ray()


def test_sync_dir_through_a_pyarrow_uri(tmp_path):
    """The object-store path of --storage, on pyarrow's file:// file system: a run folder goes
    up whole and comes back down without the names skipped (checkpoints, TensorBoard)."""
    pytest.importorskip("pyarrow")
    run = tmp_path / "scratch" / "run"
    (run / "tb").mkdir(parents=True)
    (run / "eval.csv").write_text("step,return_mean\n100,-1.0\n")
    (run / "checkpoint.pt").write_bytes(b"\x00" * 10)
    (run / "tb" / "events").write_text("e")
    uri = (tmp_path / "store").as_uri()
    fs, base = storage.uri_fs(uri)
    storage.sync_dir(str(run), f"{base}/Pendulum-v1/sac/seed_0", upload=True, fs=fs)
    stored = tmp_path / "store" / "Pendulum-v1" / "sac" / "seed_0"
    assert sorted(p.name for p in stored.rglob("*") if p.is_file()) == ["checkpoint.pt", "eval.csv", "events"]
    (stored / S.DONE).write_text(json.dumps({"argv": ["--env", "x"]}))
    assert storage.uri_marker_matches(uri, "Pendulum-v1/sac/seed_0", ["--env", "x"])
    assert not storage.uri_marker_matches(uri, "Pendulum-v1/sac/seed_0", ["--env", "y"])
    assert not storage.uri_marker_matches(uri, "Pendulum-v1/sac/seed_1", ["--env", "x"])
    back = tmp_path / "back"
    storage.sync_dir(f"{base}/Pendulum-v1/sac/seed_0", str(back), upload=False, fs=fs, skip=("checkpoint.pt", "tb"))
    assert sorted(p.name for p in back.rglob("*") if p.is_file()) == ["eval.csv", S.DONE]
    assert (back / "eval.csv").read_text() == (run / "eval.csv").read_text()


# ----------------------------------------------------------------------------- stopping the driver


def _train_rows(path: Path) -> list[dict[str, float]]:
    from integrations.common.runlog import read_csv

    return read_csv(path)


@pytest.mark.slow
def test_sigterm_to_the_local_driver_checkpoints_its_agents_and_the_rerun_resumes(tmp_path):
    """SIGTERM to the study driver: its agent checkpoints at the step it is at (no periodic
    checkpoint is due: --checkpoint-every is past the end), the driver exits 143, and the
    same command again resumes the run from that checkpoint rather than starting over."""
    import subprocess

    from integrations.common.checkpoint import load_checkpoint

    flags = [f for f in TINY]
    flags[flags.index("--checkpoint-every") + 1] = "100000"
    cmd = [sys.executable, "-m", "integrations.study", "--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0",
           "--total-steps", "300", "--eval-every", "100", "--out", str(tmp_path), "--jobs", "1",
           "--log-every", "50", *flags]
    run_dir = tmp_path / "Pendulum-v1" / "sac" / "seed_0"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    driver = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 180
        while not _train_rows(run_dir / "train.csv"):  # the agent's loop is running (updates from step 100)
            assert driver.poll() is None and time.monotonic() < deadline, "the agent did not start training"
            time.sleep(0.2)
        seen = int(_train_rows(run_dir / "train.csv")[-1]["step"])
        driver.send_signal(signal.SIGTERM)
        out, _ = driver.communicate(timeout=90)
    finally:
        if driver.poll() is None:
            driver.kill()
            driver.wait()
    assert driver.returncode == 143, out
    assert "SIGTERM: asking 1 running agents to checkpoint and stop" in out and "run the same command again" in out
    step = int(load_checkpoint(run_dir / "checkpoint.pt", require=("step",))["step"])
    assert seen <= step < 300
    log = (run_dir / "study_stdout.log").read_text()
    assert f"SIGTERM: stopped after a checkpoint at step {step} " in log
    assert not (run_dir / S.DONE).exists()
    before = _train_rows(run_dir / "train.csv")
    assert before and before[-1]["step"] <= step

    rerun = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    after = _train_rows(run_dir / "train.csv")
    # resumed: the rows up to the checkpoint are the first attempt's, steps_per_second included
    # (a fresh start would have rewritten them with its own timings), and the run went on to the end
    assert after[:len(before)] == before and after[-1]["step"] == 300
    assert int(load_checkpoint(run_dir / "checkpoint.pt", require=("step",))["step"]) == 300
    assert (run_dir / S.DONE).exists() and log.count("\n$ ") == 1
    assert (run_dir / "study_stdout.log").read_text().count("\n$ ") == 2


def test_driver_stop_kills_an_agent_that_ignores_sigterm_after_the_grace_time(tmp_path):
    import subprocess

    stopper = S.DriverStop(grace_s=0.5)
    stubborn = subprocess.Popen([sys.executable, "-c", "import signal, sys, time; signal.signal(signal.SIGTERM, "
                                 "signal.SIG_IGN); print('ready', flush=True); time.sleep(60)"], stdout=subprocess.PIPE)
    polite = subprocess.Popen([sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE)
    procs = [stubborn, polite]
    try:
        for proc in (stubborn, polite):
            assert proc.stdout.readline() == b"ready\n"
            stopper.add(proc)
        t0 = time.monotonic()
        stopper._handle(signal.SIGTERM, None)  # what the installed handler does on SIGTERM
        assert polite.wait(timeout=10) == -signal.SIGTERM  # forwarded at once
        assert stubborn.wait(timeout=10) == -signal.SIGKILL and time.monotonic() - t0 >= 0.45  # killed at 0.5 s
        late = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
        procs.append(late)
        stopper.add(late)  # an agent started after the signal is told to stop at once
        assert late.wait(timeout=10) == -signal.SIGTERM
        run = S.plan_runs(_study(tmp_path, envs=["Pendulum-v1"], seeds=[0]))[0]
        local._driver_stop = stopper
        assert local.execute(run, 1, verbose=False) == (run, S.NOT_STARTED, 0.0)  # no run starts any more
    finally:
        local._driver_stop = None
        stopper.restore()
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    with pytest.raises(SystemExit) as exc:
        stopper.exit()
    assert exc.value.code == 143
    with pytest.raises(ValueError, match="grace_s must be > 0 seconds, got 0"):
        S.DriverStop(grace_s=0)


def test_help_explains_envs_seeds_and_eval_every(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        S.parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--seeds SEEDS [SEEDS ...] seeds of every (env, algo), one run each" in text
    assert "--eval-every EVAL_EVERY evaluate every this many environment steps" in text
    assert "make_env names: a gymnasium id (HalfCheetah-v5), metaworld/<task>" in text
