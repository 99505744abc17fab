"""The closed-loop analysis made in a forked child beside the loop (rlfj._accel.forked): the value
comes back whole, a failure or a killed child is reported, nothing is forked where that is
unsafe, and a run's verdict is the same either way."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

from rlfj._accel.forked import Forked, can_fork

ROOT = Path(__file__).resolve().parent.parent
PLANAR = ROOT / "scenarios" / "planar2_circle.yaml"


#: a script's start that counts the forks rlfj._accel.forked makes (in ``forks``)
COUNT_FORKS = """
import json, os
import rlfj._accel.forked as fk
from rlfj.runner import run_scenario
forks = []
real = os.fork
def counting():
    forks.append(1)
    return real()
fk.os.fork = counting
"""


def _script(body: str, start: str = "") -> dict:
    """Run ``start`` then ``body`` in a fresh interpreter (single-threaded, so it may fork) and
    read the JSON it prints last."""
    out = subprocess.run(
        [sys.executable, "-c", start + textwrap.dedent(body)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_value_is_computed_in_a_child_and_comes_back_whole():
    got = _script(
        """
        import json, os
        import numpy as np
        from rlfj._accel.forked import Forked, can_fork
        big = np.arange(200_000, dtype=float)  # more than a pipe holds
        record = np.ones(100_000)  # the parent's alone: a hole in the child, never read there
        job = Forked.start(lambda a: (os.getpid(), a * 2.0), big, private_arrays=[record])
        record[:] = 2.0
        pid, doubled = job.result()
        try:
            os.waitpid(job._pid, os.WNOHANG)
            reaped = False
        except ChildProcessError:
            reaped = True
        print(json.dumps({"can_fork": can_fork(), "other": pid != os.getpid(),
                          "same": bool((doubled == big * 2.0).all()), "reaped": reaped}))
        """
    )
    assert got == {"can_fork": True, "other": True, "same": True, "reaped": True}


def test_what_the_child_raises_and_a_child_that_dies_are_reported():
    got = _script(
        """
        import json, os, signal
        from rlfj._accel.forked import ChildError, Forked
        def boom():
            raise ValueError("no operating point")
        def die():
            os.kill(os.getpid(), signal.SIGKILL)
        out = {}
        for name, fn in (("raised", boom), ("killed", die)):
            try:
                Forked.start(fn).result()
                out[name] = "no error"
            except ChildError as exc:
                out[name] = str(exc)
        print(json.dumps(out))
        """
    )
    assert "ValueError: no operating point" in got["raised"]
    assert f"signal {int(signal.SIGKILL)}" in got["killed"]


def test_a_cancelled_child_is_stopped_at_once():
    got = _script(
        """
        import json, time
        from rlfj._accel.forked import ChildError, Forked
        job = Forked.start(time.sleep, 60)
        t0 = time.perf_counter()
        job.cancel()
        try:
            job.result()
            err = ""
        except ChildError as exc:
            err = str(exc)
        print(json.dumps({"s": time.perf_counter() - t0, "err": err}))
        """
    )
    assert got["s"] < 5 and got["err"] == "cancelled"


def test_nothing_is_forked_from_a_thread_or_when_turned_off(monkeypatch):
    seen = []
    th = threading.Thread(target=lambda: seen.append((can_fork(), Forked.start(os.getpid))))
    th.start()
    th.join()
    assert seen[0][0] is False
    assert seen[0][1].result() == os.getpid()  # computed at once, in this process
    monkeypatch.setenv("RLFJ_FORK_ANALYSIS", "0")
    assert Forked.start(os.getpid).result() == os.getpid()


def test_a_runs_verdict_is_the_same_made_beside_the_loop_or_before_it():
    """The planar demo (shortened): its summary (timing aside) is the same with the analysis
    forked and in the loop's process, and it was forked; with DART's link steps on a thread of
    their own (rlfj.model.link_thread), started once the child has ended, it is forked too,
    and the summary is the same."""
    got = _script(
        f"""
        out = {{}}
        for mode, thread in (("0", False), ("1", False), ("1", True)):
            os.environ["RLFJ_FORK_ANALYSIS"] = mode
            res = run_scenario({str(PLANAR)!r}, write_outputs=False, link_thread=thread,
                               overrides=["simulation.duration=1.0"])
            s = res.summary
            s.pop("timing")
            key = mode + ("t" if thread else "")
            out[key] = s
            out["forks_" + key] = len(forks)
            out["steps_" + key] = res.loop.link_thread_starts  # (DART's thread started)
        print(json.dumps({{"same": out["0"] == out["1"] == out["1t"],
                          "stability": "stability" in out["1"]
                          and out["1"]["stability"] is not None,
                          "forks": [out["forks_0"], out["forks_1"], out["forks_1t"]],
                          "thread": [out["steps_0"] == 0, out["steps_1t"] > 0]}}, default=str))
        """,
        start=COUNT_FORKS,
    )
    assert got == {"same": True, "stability": True, "forks": [0, 1, 2], "thread": [True, True]}


def test_an_analysis_that_fails_in_its_child_is_reported_and_the_run_goes_on():
    got = _script(
        f"""
        import json
        import rlfj.runner as R
        import rlfj.controllers.stability as st
        def broken(built, times=None, suggest=True):
            raise RuntimeError("the IK did not converge")
        st.analyze = broken
        res = R.run_scenario({str(PLANAR)!r}, write_outputs=False, link_thread=False,
                             overrides=["simulation.duration=0.5"])
        print(json.dumps({{"status": str(res.status), "theory": res.summary.get("theory")}},
                         default=str))
        """
    )
    assert got["status"] in ("passed", "failed")
    assert "the closed-loop analysis could not run" in json.dumps(got["theory"])
    assert "the IK did not converge" in json.dumps(got["theory"])


def test_a_controller_without_a_closed_loop_analysis_forks_nothing():
    pdg = ROOT / "scenarios" / "compare" / "pd_gravity_circle.yaml"
    got = _script(
        f"""
        res = run_scenario({str(pdg)!r}, write_outputs=False,
                           overrides=["simulation.duration=0.3"])
        print(json.dumps({{"forks": len(forks), "stability": res.summary.get("stability")}}))
        """,
        start=COUNT_FORKS,
    )
    assert got == {"forks": 0, "stability": None}


def test_a_fork_that_fails_computes_the_value_here(monkeypatch):
    import rlfj._accel.forked as fk

    def no_fork() -> int:
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(fk, "can_fork", lambda: True)
    monkeypatch.setattr(fk.os, "fork", no_fork)
    assert Forked.start(os.getpid).result() == os.getpid()


def test_busy_tells_when_the_child_has_ended_and_the_value_is_still_read():
    got = _script(
        """
        import json
        import time
        from rlfj._accel.forked import Forked
        job = Forked.start(sum, [1, 2, 3])
        busy_at_once = job.busy()
        t0 = time.perf_counter()
        while job.busy() and time.perf_counter() - t0 < 30:
            time.sleep(0.001)
        ended = not job.busy()
        slow = Forked.start(time.sleep, 60)
        print(json.dumps({"ended": ended, "value": job.result(), "slow": slow.busy(),
                          "first": busy_at_once}))
        slow.cancel()
        job.cancel()  # (reaped already: nothing is killed)
        """
    )
    assert got["ended"] and got["value"] == 6 and got["slow"] is True
