"""The GPU check: everything that needs CUDA, in one command, into one results file.

On a machine with a CUDA device it runs these parts in this order, each in a process of its
own under a time limit; a part that fails or runs out of time is recorded and the next one
runs all the same:

* ``nvidia-smi``: the GPU's name, driver, memory, clocks (``nvidia-smi --query-gpu``);
* ``torch``: torch's and CUDA's versions, the device torch sees, bfloat16 support;
* ``wheels`` (with ``--wheels DIR`` only): installs the wheels in ``DIR`` into a folder the
  other parts import from (a GPU image without gymnasium or MuJoCo; ``--download-wheels``);
* ``imports``: gymnasium, MuJoCo and the agents import;
* ``tests``: every test named ``*cuda*`` in ``tests/`` (found by reading the files: the
  functions ``test_*cuda*``, today those of ``tests/test_gpu_check.py``; they skip without
  CUDA), ``python -m pytest -q -rs``;
* ``bench``: ``benchmarks/bench_precision.py --device cuda``: the update in fp32, bf16 (closed
  forms) and bf16 autocast, SAC, TD3, REDQ and CQL at the four sizes, P = 1 and 8 (and 16 at
  64x2/128), short rounds; it writes ``benchmarks/results/precision_cuda.md`` and ``.json``;
* ``ace``: a short ACE run on the GPU, ``integrations/sac_ace.py --device cuda`` on
  HalfCheetah-v5 for 3,000 steps (1,000 random, 2,000 updates at the paper's 512x2 / batch
  512, causal refits and soft resets every 1,000 / 500, ``--precision auto --threads auto``);
* ``population``: the same run with ``--population 4``.

The results file (``benchmarks/results/gpu_check.md``) names the GPU, torch, CUDA and
nvidia-smi's summary, every part's status, time and command, the tests' summary lines, the
benchmark's rows and targets and the path of its table, and each run's ``config.json``
``"resolved"`` (gradient plan, precision, threads) and last evaluation. It is rewritten after
every part, so a check cut short still leaves what it did. Logs and run folders go to
``benchmarks/_runs/gpu_check/`` (ignored by git). ``--export DIR`` copies the results file,
the benchmark's table and json and a ``gpu_check_logs.tar.gz`` of the logs and the runs' CSV
and json files into ``DIR`` after every part (four files at most).

Exit status: 0 when every part passed, 1 when any failed (the results file and the last line
printed say which), 2 at once without CUDA (one line on stderr; nothing run, nothing written).
The parts' time limits add up to more than ``--budget`` (default 560 s, within a 10-minute
command); a part starts with what is left of the budget at most, and one with under 5 s
left is recorded as not run. On an H100 the whole check is expected to take about 5 minutes.

Usage::

    python benchmarks/gpu_check.py --dry-run              # any machine: the commands it would run
    python benchmarks/gpu_check.py                        # on a machine with CUDA
    python benchmarks/gpu_check.py --download-wheels .whl # beforehand, where pip reaches PyPI
    python benchmarks/gpu_check.py --wheels .whl --export "$OUT"
    python benchmarks/gpu_check.py --only bench ace       # some parts again
"""

from __future__ import annotations

import argparse
import ast
import csv
import importlib.metadata
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tarfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "gpu_check.md"
BENCH_OUT = ROOT / "benchmarks" / "results" / "precision_cuda"
WORK = ROOT / "benchmarks" / "_runs" / "gpu_check"
#: bench_precision's four sizes (tests/test_gpu_check.py checks they are its SIZES)
SIZES = ("64x2/128", "256x2/256", "512x2/512", "1024x3/512")
#: what the agents need that a bare CUDA image may lack (torch, numpy, scikit-learn, etc. it has)
WHEELS = ("gymnasium", "farama-notifications", "mujoco", "glfw", "pyopengl")
#: seconds left under which a part is not started
LEAST = 5.0
PY = "python"  # how commands are shown; they run with sys.executable

TORCH_FACTS = (
    'import json, torch; p = torch.cuda.get_device_properties(0); print(json.dumps({'
    '"torch": torch.__version__, "cuda": torch.version.cuda, "cudnn": torch.backends.cudnn.version(), '
    '"devices": torch.cuda.device_count(), "name": p.name, "capability": f"{p.major}.{p.minor}", '
    '"memory_gib": round(p.total_memory / 2**30, 1), "multiprocessors": p.multi_processor_count, '
    '"bf16": torch.cuda.is_bf16_supported(), "tf32_matmul": torch.backends.cuda.matmul.allow_tf32}, indent=1))'
)
IMPORTS = (
    'import gymnasium, mujoco, numpy, sklearn, torch; import integrations.sac_ace, integrations.common.population; '
    'gymnasium.make("HalfCheetah-v5").reset(seed=0); '
    'print("gymnasium", gymnasium.__version__, "| mujoco", mujoco.__version__, "| numpy", numpy.__version__, '
    '"| scikit-learn", sklearn.__version__, "| torch", torch.__version__)'
)
#: the tests part when no test is named *cuda* (a bare pytest would run the whole suite)
NO_TESTS = 'raise SystemExit("gpu_check: no test function named *cuda* in tests/test_*.py")'
#: the short runs' settings (both parts; the population adds --population 4)
RUN_FLAGS = ("--device", "cuda", "--env", "HalfCheetah-v5", "--total-steps", "3000", "--learning-starts", "1000",
             "--eval-every", "1500", "--eval-episodes", "2", "--causal-interval", "1000", "--causal-sample-size", "1000",
             "--reset-interval", "500", "--reset-start", "500", "--checkpoint-every", "3000", "--log-every", "500",
             "--precision", "auto", "--threads", "auto", "--no-progress", "--seed", "0")
BENCH_FLAGS = ("--device", "cuda", "--agents", "sac", "td3", "redq", "cql", "--sizes", *SIZES, "--population", "1", "8",
               "--rounds", "3", "--seconds", "0.25", "--rate-seconds", "0.05", "--warmup", "3")


@dataclass(frozen=True)
class Part:
    """One step of the check: a command, its time limit, where its output goes."""

    name: str
    argv: tuple[str, ...]
    timeout: float
    what: str
    out: Path | None = None  # a run's folder (removed before it runs)

    def shown(self) -> str:
        argv = [PY if a == sys.executable else _rel(a) for a in self.argv]
        return shlex.join(argv)


@dataclass
class Outcome:
    part: Part
    status: str = "not run"
    ok: bool = False
    seconds: float = 0.0
    log: Path | None = None


def _rel(text: str | Path) -> str:
    """``text`` relative to the repository when it is a path inside it."""
    s = str(text)
    root = str(ROOT) + os.sep
    return s[len(root):] if s.startswith(root) else s


# ----------------------------------------------------------------------------- the plan


def cuda_tests(tests: Path = ROOT / "tests") -> list[str]:
    """The node ids of every test function whose name contains ``cuda`` in ``tests/test_*.py``
    (module level or in a ``Test*`` class), found by parsing the files: nothing is imported.

    Example:
        >>> all("::" in t and "cuda" in t.rsplit("::", 1)[1] for t in cuda_tests())
        True
    """
    found = []
    for path in sorted(tests.glob("test_*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        where = f"{path.relative_to(tests.parent).as_posix()}::"
        for node in tree.body:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and _is_cuda_test(node.name):
                found.append(where + node.name)
            elif isinstance(node, ast.ClassDef) and node.name.startswith("Test"):
                found += [f"{where}{node.name}::{f.name}" for f in node.body
                          if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef) and _is_cuda_test(f.name)]
    return found


def _is_cuda_test(name: str) -> bool:
    return name.startswith("test") and "cuda" in name.lower()


def plan(args: argparse.Namespace) -> list[Part]:
    """Every part, in order (``--only`` keeps some)."""
    py, work, tests = sys.executable, Path(args.work), cuda_tests()
    parts = [
        Part("nvidia-smi", ("nvidia-smi", "--query-gpu=name,driver_version,memory.total,memory.used,utilization.gpu,"
                            "temperature.gpu,power.draw,power.limit,clocks.max.sm,clocks.max.mem,pstate",
                            "--format=csv"), 20, "the driver's view of the GPU"),
        Part("torch", (py, "-c", TORCH_FACTS), 60, "torch's and CUDA's versions, the device torch sees"),
    ]
    if args.wheels:
        wheels = sorted(str(p) for p in Path(args.wheels).glob("*.whl")) or [str(Path(args.wheels) / "*.whl")]
        parts.append(Part("wheels", (py, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                                     "--no-cache-dir", "--upgrade", "--target", str(work / "site"), *wheels),
                          90, f"the wheels in {_rel(args.wheels)} into {_rel(work / 'site')}"))
    parts += [
        Part("imports", (py, "-c", IMPORTS), 60, "gymnasium, MuJoCo, HalfCheetah-v5 and the agents import"),
        Part("tests", (py, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *tests) if tests
             else (py, "-c", NO_TESTS), 120, "the tests named `*cuda*` (skipped without CUDA)"),
        Part("bench", (py, str(ROOT / "benchmarks" / "bench_precision.py"), *BENCH_FLAGS, "--out", str(args.bench_out)),
             240, "fp32 / bf16 / bf16 autocast updates on the GPU at the four sizes"),
        Part("ace", (py, str(ROOT / "integrations" / "sac_ace.py"), *RUN_FLAGS, "--out", str(work / "ace")), 90,
             "a short ACE run on the GPU", out=work / "ace"),
        Part("population", (py, str(ROOT / "integrations" / "sac_ace.py"), *RUN_FLAGS, "--population", "4",
                            "--out", str(work / "population")), 90,
             "the same with --population 4", out=work / "population"),
    ]
    return [p for p in parts if not args.only or p.name in args.only]


def download_command(target: str | Path, python_version: str = "3.12") -> list[str]:
    """``pip download`` of :data:`WHEELS` at the versions installed here, for a Linux x86-64
    CPython of ``python_version`` (the device image's)."""
    try:
        pins = [f"{name}=={importlib.metadata.version(name)}" for name in WHEELS]
    except importlib.metadata.PackageNotFoundError as err:
        raise SystemExit(f"gpu_check: --download-wheels pins the versions installed here, and {err.name} is not "
                         "installed (pip install -e '.[agents]')") from None
    platforms = [f"--platform={p}" for p in ("manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                                             "manylinux2014_x86_64", "manylinux1_x86_64")]
    return [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
            f"--python-version={python_version}", "--implementation=cp", *platforms, "-d", str(target), *pins]


# ----------------------------------------------------------------------------- running


def child_env(args: argparse.Namespace) -> dict[str, str]:
    """The parts' environment: the repository (and the installed wheels) on ``PYTHONPATH``."""
    paths = [str(ROOT)] + ([str(Path(args.work) / "site")] if args.wheels else [])
    if os.environ.get("PYTHONPATH"):
        paths.append(os.environ["PYTHONPATH"])
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "PYTHONUNBUFFERED": "1", "MPLBACKEND": "Agg"}


def run_part(part: Part, timeout: float, log: Path, env: dict[str, str]) -> Outcome:
    """Run ``part`` with its output in ``log``; stopped (its whole process group) after ``timeout`` s."""
    outcome = Outcome(part, log=log)
    if part.out is not None:
        shutil.rmtree(part.out, ignore_errors=True)
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    with log.open("w", encoding="utf-8") as out:
        out.write(f"$ {part.shown()}\n")
        out.flush()
        try:
            proc = subprocess.Popen(list(part.argv), cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
        except OSError as err:
            out.write(f"could not start: {err}\n")
            outcome.status, outcome.seconds = f"failed: could not start ({err.strerror or err})", 0.0
            return outcome
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            _stop(proc)
            outcome.status = f"failed: timed out after {timeout:.0f} s"
        else:
            outcome.ok = rc == 0
            outcome.status = "passed" if rc == 0 else f"failed: exit status {rc}"
    outcome.seconds = time.perf_counter() - start
    return outcome


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM to the part's process group, SIGKILL 10 s later if it is still there."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_all(parts: Sequence[Part], args: argparse.Namespace, header: dict[str, str] | None = None) -> int:
    """Every part in order within ``args.budget`` s; the results file (and ``--export``) after each.
    Returns the exit status: 0 if every part passed, else 1."""
    work, env, t0 = Path(args.work), child_env(args), time.perf_counter()
    outcomes = [Outcome(p) for p in parts]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    for i, outcome in enumerate(outcomes):
        left = args.budget - (time.perf_counter() - t0)
        part = outcome.part
        if left < LEAST:
            outcome.status = f"failed: not run, {max(left, 0):.0f} s of the {args.budget:.0f} s budget left"
        else:
            limit = min(part.timeout, left)
            print(f"[{part.name}] {part.what} (at most {limit:.0f} s)", flush=True)
            outcomes[i] = outcome = run_part(part, limit, work / "logs" / f"{part.name}.log", env)
        print(f"[{part.name}] {outcome.status} ({outcome.seconds:.1f} s)", flush=True)
        write_results(outcomes, args, started, time.perf_counter() - t0, header or {}, done=i + 1)
        if args.export:
            export(args)
    failed = [o.part.name for o in outcomes if not o.ok]
    print(f"gpu_check: {len(outcomes) - len(failed)} of {len(outcomes)} parts passed"
          + (f"; failed: {', '.join(failed)}" if failed else "") + f"; wrote {_rel(args.results)}", flush=True)
    return 1 if failed else 0


def export(args: argparse.Namespace) -> None:
    """Copy the results file, the benchmark's table and json, and a tarball of the logs and the
    runs' small files (CSV, json) into ``args.export``."""
    dest = Path(args.export)
    dest.mkdir(parents=True, exist_ok=True)
    stem = Path(args.bench_out)
    for path in (Path(args.results), stem.with_suffix(".md"), stem.with_suffix(".json")):
        if path.is_file():
            shutil.copy2(path, dest / path.name)
    work = Path(args.work)
    with tarfile.open(dest / "gpu_check_logs.tar.gz", "w:gz") as tar:
        for path in sorted(work.rglob("*")):
            if path.is_file() and "site" not in path.relative_to(work).parts and path.suffix in (".log", ".csv", ".json"):
                tar.add(path, arcname=str(path.relative_to(work.parent)))


# ----------------------------------------------------------------------------- the results file


def _log_lines(outcome: Outcome) -> list[str]:
    if outcome.log is None or not outcome.log.is_file():
        return []
    return outcome.log.read_text(encoding="utf-8", errors="replace").splitlines()[1:]  # without the "$ command"


def _block(lines: Sequence[str]) -> list[str]:
    return ["```text", *lines, "```", ""] if lines else ["(no output)", ""]


def _test_lines(lines: Sequence[str]) -> list[str]:
    """pytest's outcome lines (FAILED / ERROR / SKIPPED) and its final summary line."""
    keep = [line for line in lines if line.startswith(("FAILED", "ERROR", "SKIPPED", "XFAIL", "XPASS"))]
    summary = [line for line in lines if " in " in line and any(w in line for w in (" passed", " failed", " skipped",
                                                                                     " error", " deselected",
                                                                                     "no tests ran"))]
    return keep + summary[-1:]


def _csv_rows(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(path.open(encoding="utf-8"))) if path.is_file() else []


def _run_summary(out: Path) -> list[str]:
    """The runs under ``out`` (one, or a population's members): their ``config.json``
    ``"resolved"`` (members that resolved alike once), and each one's last evaluation, causal
    fits and soft resets."""
    lines: list[str] = []
    groups: dict[str, list[Path]] = {}
    for config in sorted(out.rglob("config.json")):
        try:
            record = json.loads(config.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            lines.append(f"- `{_rel(config)}`: unreadable ({err})")
            continue
        resolved = record.get("resolved", {})
        other = "; ".join(f"{k}: {v}" for k, v in resolved.items() if k != "gradients")
        grads = "; ".join(f"{k}: {v}" for k, v in resolved.get("gradients", {}).items())
        key = (f"device {record.get('device')}, {record.get('hidden')}x{record.get('layers')} / batch "
               f"{record.get('batch_size')}; resolved: {other or '-'}\n  - gradients: {grads or '-'}")
        groups.setdefault(key, []).append(config.parent)
    for key, folders in groups.items():
        names = ", ".join(f"`{_rel(f)}`" for f in folders)
        lines += f"- {names}: {key}".split("\n")
        for folder in folders:
            evals = _csv_rows(folder / "eval.csv")
            fits, resets = len(_csv_rows(folder / "fits.csv")), len(_csv_rows(folder / "resets.csv"))
            last = (f"last evaluation at step {evals[-1].get('step')}: return {float(evals[-1]['return_mean']):.1f} "
                    f"(std {float(evals[-1]['return_std']):.1f}; {len(evals)} evaluations)" if evals
                    else "no evaluation written")
            lines.append(f"  - `{folder.name}`: {last}; {fits} causal fits, {resets} soft resets")
    return lines or ["- no config.json written"]


def _details(outcome: Outcome, args: argparse.Namespace) -> list[str]:
    name, lines = outcome.part.name, _log_lines(outcome)
    if name in ("torch", "imports"):
        how = f"{outcome.part.what}."
    elif name == "tests":
        ids = [a for a in outcome.part.argv if "::" in a]
        how = (f"`{shlex.join([PY, *outcome.part.argv[1:len(outcome.part.argv) - len(ids)]])}` on {len(ids)} tests: "
               + ", ".join(f"`{t}`" for t in ids))
    else:
        how = f"`{outcome.part.shown()}`"
    out = [f"## {name}: {outcome.status}", "", how, ""]
    if outcome.status == "not run":
        return out[:2]
    if name in ("nvidia-smi", "torch", "imports", "wheels"):
        out += _block(lines[-40:])
    elif name == "tests":
        out += _block(_test_lines(lines))
    elif name == "bench":
        stem = Path(args.bench_out)
        table = stem.with_suffix(".md")
        out += [f"Table: `{_rel(table)}` and `{_rel(stem.with_suffix('.json'))}`" if table.is_file()
                else "No table written (the rows printed so far are below).", ""]
        out += _block([line for line in lines if line.split(" ", 1)[0] in ("sac", "td3", "redq", "cql", "target",
                                                                             "wrote")])
    elif outcome.part.out is not None:
        out += _run_summary(outcome.part.out) + [""]
        said = [line for line in lines if line.startswith(("finished ", "precision:", "threads:", "gradients:", "note:",
                                                          "warning", "Warning", "no soft reset"))]
        out += _block(list(dict.fromkeys(said))[:24])  # a population's members say the same lines
    if not outcome.ok and name not in ("nvidia-smi", "torch", "imports", "wheels"):
        out += [f"The last lines of `{_rel(outcome.log) if outcome.log else '-'}`:", ""] + _block(lines[-25:])
    return out


def write_results(outcomes: Sequence[Outcome], args: argparse.Namespace, started: str, seconds: float,
                  header: dict[str, str], done: int) -> None:
    ran = outcomes[:done]
    failed = [o.part.name for o in ran if not o.ok]
    status = ("still running" if done < len(outcomes) else
              "every part passed" if not failed else f"failed: {', '.join(failed)}")
    lines = ["# GPU check", "",
             f"Written by `{args.command}` ({started}, {seconds / 60:.1f} minutes): **{status}** "
             f"({done - len(failed)} of {len(outcomes)} parts passed"
             + (f", {len(outcomes) - done} still to run" if done < len(outcomes) else "") + ").", ""]
    if header:
        lines += [", ".join(f"{k}: {v}" for k, v in header.items()) + ".", ""]
    lines += ["| part | status | seconds | limit (s) | what |", "|---|---|---:|---:|---|"]
    lines += [f"| {o.part.name} | {o.status} | {o.seconds:.1f} | {o.part.timeout:.0f} | {o.part.what} |" for o in outcomes]
    lines.append("")
    for outcome in ran:
        lines += _details(outcome, args)
    path = Path(args.results)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines).rstrip("\n") + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------- main


def no_cuda_reason() -> str | None:
    """Why this machine cannot run the check (None: it can)."""
    try:
        import torch
    except Exception as err:  # noqa: BLE001 - any import failure is the same answer
        return f"torch does not import ({type(err).__name__}: {err})"
    if not torch.cuda.is_available():
        return f"no CUDA device (torch {torch.__version__}: torch.cuda.is_available() is False)"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    names = ("nvidia-smi", "torch", "wheels", "imports", "tests", "bench", "ace", "population")
    parser.add_argument("--dry-run", action="store_true", help="print the parts' commands and exit (any machine)")
    parser.add_argument("--only", nargs="+", choices=names, default=None, help="run these parts only")
    parser.add_argument("--budget", type=float, default=560.0, help="seconds for all parts together")
    parser.add_argument("--results", default=str(RESULTS), help="the results file")
    parser.add_argument("--bench-out", default=str(BENCH_OUT), help="bench_precision's --out stem")
    parser.add_argument("--work", default=str(WORK), help="logs, run folders, installed wheels")
    parser.add_argument("--wheels", default=None, help="install the wheels in this folder first (see --download-wheels)")
    parser.add_argument("--export", default=None, help="copy the results, the table and a tarball of the logs here")
    parser.add_argument("--download-wheels", default=None, metavar="DIR",
                        help=f"download wheels of {', '.join(WHEELS)} (the versions installed here) for the GPU "
                        "image into DIR, and exit; needs PyPI, not CUDA")
    parser.add_argument("--python-version", default="3.12", help="--download-wheels: the GPU image's Python")
    args = parser.parse_args(argv)
    args.command = "python benchmarks/gpu_check.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.command = args.command.strip()
    for name in ("results", "bench_out", "work", "wheels", "export"):  # the parts run in the repository's root
        if getattr(args, name) is not None:
            setattr(args, name, str(Path(getattr(args, name)).resolve()))
    if args.budget <= LEAST:
        parser.error(f"--budget must be > {LEAST:g} s, got {args.budget:g}")
    if args.download_wheels:
        cmd = download_command(args.download_wheels, args.python_version)
        print(shlex.join([PY, *cmd[1:]]), flush=True)
        return 0 if args.dry_run else subprocess.run(cmd, check=False).returncode
    parts = plan(args)
    if args.dry_run:
        tests = [a for p in parts if p.name == "tests" for a in p.argv if "::" in a]
        print(f"# gpu_check: {len(parts)} parts, at most {args.budget:.0f} s in all; results: {_rel(args.results)}; "
              f"logs and runs: {_rel(args.work)}")
        for p in parts:
            print(f"[{p.name}] (at most {p.timeout:.0f} s) {p.shown()}")
        if any(p.name == "tests" for p in parts):
            print(f"# tests: {len(tests)} named *cuda*: " + " ".join(tests))
        return 0
    reason = no_cuda_reason()
    if reason is not None:
        print(f"gpu_check: {reason}; nothing was run or written. Run it on a machine with an NVIDIA GPU "
              "(--dry-run lists what it runs).", file=sys.stderr)
        return 2
    import torch

    header = {"GPU": torch.cuda.get_device_name(0), "torch": torch.__version__, "CUDA": str(torch.version.cuda),
              "Python": sys.version.split()[0]}
    return run_all(parts, args, header)


if __name__ == "__main__":
    sys.exit(main())
