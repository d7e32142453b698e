"""A study on a real two-node Ray cluster (issue 32.12): a head and a worker node started with
``ray start`` on loopback, the study driver joining with ``--address``. Both nodes must run
runs, every evaluation line must reach the driver exactly once, and the report must come out.

The cluster is this test's own: its own temporary folder and ports, each node a
``ray start --block`` process in a session of its own, stopped through its process group
at the end, also when the test fails (``ray stop`` would stop every Ray on the machine).
"""

from __future__ import annotations

import collections
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.test_study import TINY

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
#: An evaluation line, also as Ray forwards a task's print: "(ray_execute pid=..., ip=...) [run] step ...".
EVAL_LINE = re.compile(r"^(?:\([^)]*\) )?\[(?P<run>[^\]]+)\] step (?P<step>[\d,]+): return ")
ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Ray colours the prefix of the lines it forwards
DONE_LINE = re.compile(r"^\[\d+/\d+\] (?P<run>.+?): ok in [\d.]+ min on node (?P<node>\w+)")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    """Stop ``ray start --block`` nodes, all at once: SIGTERM to each one's process group (it
    stops the Ray processes it started), then SIGKILL to what is left."""
    for sig, wait in ((signal.SIGTERM, 30.0), (signal.SIGKILL, 10.0)):
        live = [p for p in procs if p.poll() is None]
        for proc in live:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        for proc in live:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        if all(p.poll() is not None for p in procs):
            break
    time.sleep(2.0)  # the nodes' daemons may outlive their command by a moment
    for proc in procs:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _node(ray: str, args: list[str], temp: Path, log: Path) -> subprocess.Popen[bytes]:
    ports = _free_ports(6)
    cmd = [ray, "start", "--block", "--node-ip-address=127.0.0.1", "--num-cpus=1", "--num-gpus=0",
           f"--node-manager-port={ports[0]}", f"--object-manager-port={ports[1]}",
           f"--dashboard-agent-grpc-port={ports[2]}", f"--metrics-export-port={ports[3]}",
           f"--dashboard-agent-listen-port={ports[4]}", f"--runtime-env-agent-port={ports[5]}",
           "--disable-usage-stats", *args]
    # no drain on SIGTERM: Ray (2.61 here) otherwise waits up to 30 s per node for work that this
    # test's teardown has already finished
    env = {**os.environ, "RAY_TMPDIR": str(temp), "RAY_USAGE_STATS_ENABLED": "0", "RAY_GRACEFUL_SHUTDOWN_DRAIN_TIMEOUT_S": "0"}
    return subprocess.Popen(cmd, stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env, start_new_session=True)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[str]:
    """A head and a worker node on 127.0.0.1, one CPU each; yields the head's address."""
    pytest.importorskip("ray")
    ray = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    if not Path(ray).is_file():
        pytest.skip("no `ray` command next to this Python")
    temp = Path("/tmp") / f"acer{os.getpid()}"  # short: Ray's socket paths must stay under 108 bytes
    temp.mkdir(exist_ok=True)
    gcs, client, worker_lo = _free_ports(3)
    address = f"127.0.0.1:{gcs}"
    nodes: list[subprocess.Popen[bytes]] = []
    try:
        nodes.append(_node(ray, ["--head", f"--port={gcs}", f"--ray-client-server-port={client}",
                                 "--include-dashboard=false", f"--temp-dir={temp}"], temp, tmp_path / "head.log"))
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "Ray runtime started" not in (tmp_path / "head.log").read_text(errors="replace"):
            assert nodes[0].poll() is None, (tmp_path / "head.log").read_text(errors="replace")[-3000:]
            time.sleep(0.5)
        nodes.append(_node(ray, [f"--address={address}"], temp, tmp_path / "worker.log"))
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "Ray runtime started" not in (tmp_path / "worker.log").read_text(errors="replace"):
            assert nodes[1].poll() is None, (tmp_path / "worker.log").read_text(errors="replace")[-3000:]
            time.sleep(0.5)
        yield address
    finally:
        _stop(nodes)
        shutil.rmtree(temp, ignore_errors=True)


def test_a_study_on_a_two_node_cluster_uses_both_and_prints_each_evaluation_once(cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "study"
    argv = [sys.executable, "-m", "integrations.study", "--backend", "ray", "--address", cluster, "--cpus-per-run", "1",
            "--algos", "sac", "--envs", "Pendulum-v1", "--seeds", "0", "1", "--total-steps", "300",
            "--eval-every", "100", "--out", str(out), *TINY]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True, timeout=420)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = [ANSI.sub("", line) for line in proc.stdout.splitlines()]
    evals = collections.Counter((m["run"], m["step"]) for line in lines if (m := EVAL_LINE.match(line)))
    assert sorted({run for run, _ in evals}) == [f"sac Pendulum-v1 seed {k}" for k in range(2)], proc.stdout[-3000:]
    assert sorted({step for _, step in evals}) == ["100", "200", "300"]
    twice = {key: n for key, n in evals.items() if n != 1}
    assert not twice, f"evaluation lines printed more than once: {twice}"
    nodes = {m["run"]: m["node"] for line in lines if (m := DONE_LINE.match(line))}
    # two runs of one CPU each, submitted at once, on two one-CPU nodes: one on each
    assert len(nodes) == 2 and len(set(nodes.values())) == 2, f"runs per node: {nodes}"
    report = (out / "study.md").read_text(encoding="utf-8")
    assert "Pendulum-v1" in report and "sac" in report
