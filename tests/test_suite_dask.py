"""The Dask executor: a real `dask scheduler` and two `dask worker` processes on 127.0.0.1, one
killed mid-suite (its case is re-run on the other), and the LocalCluster path against a local
run of the same case (identical results).

The killed worker holds its case until it is killed: a preload script (``--preload``) makes its
``run_case`` tell the test which case it holds, over a socket the test waits on, and then
wait for ever. The kill then always lands while that case runs, however fast the machine."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import rlfj
from rlfj.tools.suite import run_suite
from rlfj.tools.suite.progress import PlainProgress

from .conftest import ROOT, SCENARIOS

DASK = Path(sys.executable).parent / "dask"
PLANAR = SCENARIOS / "planar2_circle.yaml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sweep(tmp_path: Path, betas: list[float], duration: float) -> Path:
    p = tmp_path / "dask_sweep.yaml"
    p.write_text(
        f"extends: {PLANAR}\nname: dk\nsimulation: {{duration: {duration}}}\n"
        "criteria:\n  - {name: tracking, type: error_ball, radius: 0.05}\n"
        f"sweep:\n  grid:\n    controller.gains.beta: {betas}\n"
    )
    return p


def quiet() -> PlainProgress:
    return PlainProgress(open(os.devnull, "w"))  # noqa: SIM115


GATE = """
import socket
import threading

import rlfj.tools.suite.executors as executors


def run_case(case, *args, **kwargs):  # the task of a case: tell the test, then hold it
    with socket.create_connection(("127.0.0.1", {port})) as s:
        s.sendall(case.name.encode() + b"\\n")
        threading.Event().wait()  # until the test kills this worker


executors.run_case = run_case  # what the client's task (pickled by reference) resolves to
"""


@contextlib.contextmanager
def cluster(tmp_path: Path, gate_port: int | None = None):
    """A scheduler and two single-threaded workers (no nanny: a killed worker stays dead);
    with ``gate_port``, worker A holds the first case it gets and says which, on that port."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs: dict[str, subprocess.Popen] = {}
    logs = []

    def start(name: str, args: list[str]) -> None:
        log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115
        logs.append(log)
        procs[name] = subprocess.Popen(
            [str(DASK), *args],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    try:
        start(
            "scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"]
        )
        gate = []
        if gate_port is not None:
            (tmp_path / "gate.py").write_text(GATE.format(port=gate_port))
            gate = ["--preload", str(tmp_path / "gate.py")]
        for name in ("wA", "wB"):
            start(
                name,
                [
                    "worker",
                    *(gate if name == "wA" else []),
                    address,
                    "--name",
                    name,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
            )
        yield address, procs
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        for log in logs:
            log.close()


@pytest.mark.slow
def test_a_worker_killed_mid_suite_has_its_case_rerun(tmp_path):
    from distributed import Client

    path = sweep(tmp_path, [200.0, 2000.0, 3000.0, 5000.0], 1.0)
    gate = socket.create_server(("127.0.0.1", 0))
    gate.settimeout(180)  # the bound on waiting for worker A to hold a case
    with (
        gate,
        cluster(tmp_path, gate.getsockname()[1]) as (address, procs),
        Client(address, timeout=60) as client,
    ):
        client.wait_for_workers(2, timeout=120)
        names = {a: w["name"] for a, w in client.scheduler_info()["workers"].items()}
        addr_a = next(a for a, n in names.items() if n == "wA")
        addr_b = next(a for a, n in names.items() if n == "wB")
        out: dict = {}

        def go() -> None:
            try:
                out["result"] = run_suite(
                    [path],
                    out_dir=tmp_path / "out",
                    executor="dask",
                    scheduler=address,
                    report=False,
                    progress=quiet(),
                )
            except BaseException as exc:  # noqa: BLE001 - reported by the main thread
                out["error"] = exc

        thread = threading.Thread(target=go)
        thread.start()
        conn, _ = gate.accept()  # worker A holds a case now, and until it is killed
        with conn, conn.makefile() as words:
            victim = words.readline().strip()
        assert victim.startswith("dk-beta_"), victim
        os.killpg(procs["wA"].pid, signal.SIGKILL)
        thread.join(300)
        assert not thread.is_alive()
    assert "error" not in out, out.get("error")
    res = out["result"]
    assert res.passed, [(r.name, r.status, r.message) for r in res.results]
    assert [r.name for r in res.results] == [
        "dk-beta_200",
        "dk-beta_2000",
        "dk-beta_3000",
        "dk-beta_5000",
    ]
    seen = (victim, addr_a, addr_b, [(r.name, r.worker) for r in res.results])
    assert res.result(victim).worker == addr_b, seen  # re-run on the surviving worker
    assert all(r.summary["timing"]["physics_steps"] == 10000 for r in res.results)


@pytest.mark.slow
def test_local_cluster_gives_the_same_results_as_the_local_pool(tmp_path):
    path = sweep(tmp_path, [2000.0], 0.3)
    via_dask = run_suite(
        [path], out_dir=tmp_path / "dask", executor="dask", jobs=1, report=False, progress=quiet()
    )
    local = run_suite([path], out_dir=tmp_path / "local", jobs=1, report=False, progress=quiet())
    assert via_dask.passed and local.passed
    [a], [b] = via_dask.results, local.results
    assert a.worker.startswith("tcp://127.0.0.1:") and not b.worker.startswith("tcp://")
    assert (a.name, a.key, a.status) == (b.name, b.key, b.status)
    assert a.summary["metrics"] == b.summary["metrics"]
    assert a.summary["criteria"] == b.summary["criteria"]
    fa = rlfj.read_run(Path(a.out_dir) / "run.mcap")
    fb = rlfj.read_run(Path(b.out_dir) / "run.mcap")
    assert list(fa.columns) == list(fb.columns)
    assert np.array_equal(fa.to_numpy(), fb.to_numpy(), equal_nan=True)
