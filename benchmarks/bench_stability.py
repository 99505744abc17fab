"""How often the stability analysis (rlfj.controllers.stability) predicts what the simulation does.

Cases on three arms (the planar demo, a 6-DOF iiwa14 with joint3 welded, the 7-DOF iiwa14
scenario), each a short run of the shipped scenario with one or several of: the controller
rate, k_a, b/epsilon, beta, gamma, K_hat/K, K, B, the link inertia (all links, or the last
one) changed. One-at-a-time sweeps around the shipped values, then seeded random combinations;
the cases are fixed by the seed, not chosen by their outcome.

Each case is screened (:func:`rlfj.controllers.stability.analyze`) before it runs, then
simulated for ``DURATION_S`` (``run_scenario(..., write_outputs=False)``). The simulated outcome:

* ``diverged``: the run diverged (a non-finite state), stopped at a singular J_a, lost the
  path (max ||e|| > ``LOST_E`` m, larger than any of the paths: the arm has left its path, whatever
  bounds it), or its command is growing: max |u| over the last eighth of the run is more than
  ``GROWTH`` times that over the fourth eighth and rises over the last three eighths (an
  unstable mode growing that has not overflowed yet);
* ``chattering``: bounded, and the command zig-zags: in the second half of the run, on some
  joint, more than ``ZIGZAG`` of the control samples reverse the direction of the change of u
  (Delta u_k Delta u_{k-1} < 0) with a step larger than 1e-3 of that joint's range of u;
* ``bounded``: otherwise.

Figures: ``stability_prediction_agreement`` (predicted stable or chattering and the run
bounded or chattering, or predicted unstable and the run diverged), the three-class agreement,
the confusion matrix (predicted x simulated) and the screening time per candidate.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import PLANAR, ROOT, SEVEN_DOF, record  # noqa: E402

SIX_DOF = ROOT / "benchmarks" / "stability" / "iiwa14_6dof.yaml"
DURATION_S = 2.0
LOST_E = 0.5
ZIGZAG = 0.3
GROWTH = 10.0
SEED = 15
N_RANDOM = 22
PREDICTED = ("stable", "chattering", "unstable")
SIMULATED = ("bounded", "chattering", "diverged")

#: one-at-a-time factors (multiplying the shipped value; "rate" divides the decimation)
OAT: dict[str, list[float]] = {
    "rate": [0.1, 0.2, 0.25, 0.33, 0.5],
    "ka": [0.01, 0.3, 3.0, 10.0, 30.0, 100.0],
    "b_eps": [0.01, 0.1, 3.0, 10.0, 30.0, 100.0],
    "beta": [0.1, 0.5, 2.0, 3.0, 5.0, 10.0],
    "gamma": [0.25, 0.5, 2.0, 4.0],
    "khat": [0.5, 0.8, 0.9, 1.2, 1.5],
    "K": [0.1, 0.3, 3.0, 10.0],
    "B": [0.1, 0.3, 3.0, 10.0],
    "mass": [0.3, 3.0],
    "last_link": [0.01, 0.1, 10.0],
}
#: log-ranges of the random combinations
RANDOM: dict[str, tuple[float, float]] = {
    "rate": (0.2, 1.0),
    "ka": (0.1, 30.0),
    "b_eps": (0.1, 100.0),
    "beta": (0.2, 5.0),
    "gamma": (0.5, 2.0),
    "khat": (0.7, 1.3),
    "K": (0.3, 3.0),
    "B": (0.3, 3.0),
    "last_link": (0.05, 3.0),
}


def _scaled_urdf(src: Path, factor: float, last_only: bool, out_dir: Path) -> Path:
    """The URDF with link masses and inertias times ``factor`` (all links, or the last link
    with mass), written next to nothing else (the arms here have no meshes)."""
    tree = ET.parse(src)
    links = [ln for ln in tree.getroot().iter("link") if ln.find("inertial") is not None]
    for ln in links[-1:] if last_only else links:
        inertial = ln.find("inertial")
        assert inertial is not None
        m = inertial.find("mass")
        if m is not None:
            m.set("value", repr(float(m.get("value", "0")) * factor))
        i = inertial.find("inertia")
        if i is not None:
            for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                if k in i.attrib:
                    i.set(k, repr(float(i.get(k, "0")) * factor))
    out = out_dir / f"{src.stem}_{'last' if last_only else 'all'}_{factor:.6g}.urdf"
    tree.write(out)
    return out


def _overrides(path: Path, factors: dict[str, float], tmp: Path) -> list[str]:
    """--set overrides of the case (factors of the shipped values)."""
    from rlfj.runner import build
    from rlfj.scenario.load import load_scenario

    scn = load_scenario(path)
    spec = scn.spec
    c = spec.controller
    g = c.gains
    b = build(scn)
    names = list(b.model.joint_names)
    K, B = b.plant.K.copy(), b.plant.B.copy()
    n = len(names)
    khat = np.asarray(
        1.0 if c.nominal_stiffness is None else c.nominal_stiffness, dtype=float
    ) * np.ones(n)
    beta = np.asarray(g.beta, dtype=float) * np.ones(3)
    ov = [f"simulation.duration={DURATION_S}"]
    f = factors
    if "rate" in f:
        d0 = b.decimation
        d = max(1, int(round(d0 / f["rate"])))
        ov.append(f"controller.rate={1.0 / (d * spec.simulation.dt)!r}")
    if "ka" in f:
        ov.append(f"controller.gains.ka={g.ka * f['ka']!r}")
    if "b_eps" in f:  # b/epsilon times the factor, b kept
        ov.append(f"controller.gains.epsilon={g.epsilon / f['b_eps']!r}")
    if "beta" in f:
        ov.append(f"controller.gains.beta={[float(v) for v in beta * f['beta']]!r}")
    if "gamma" in f:
        ov.append(f"controller.gains.gamma={g.gamma * f['gamma']!r}")
    kscale = f.get("K", 1.0)
    khat_new = khat * kscale * f.get("khat", 1.0)
    if "K" in f or "khat" in f:
        ov.append(f"controller.nominal_stiffness={[float(v) for v in khat_new]!r}")
    for j, name in enumerate(names):
        if "K" in f:
            ov.append(f"robot.joints.{name}.stiffness={float(K[j] * kscale)!r}")
        if "B" in f:
            ov.append(f"robot.joints.{name}.rotor_inertia={float(B[j] * f['B'])!r}")
    if "mass" in f or "last_link" in f:
        urdf = scn.resolve_path(spec.robot.urdf)
        if "mass" in f:
            urdf = _scaled_urdf(urdf, f["mass"], False, tmp)
        if "last_link" in f:
            urdf = _scaled_urdf(urdf, f["last_link"], True, tmp)
        ov.append(f"robot.urdf={str(urdf)}")
    return ov


def cases() -> list[tuple[str, Path, dict[str, float]]]:
    """(arm, scenario, factors) of every case, fixed by SEED."""
    rng = np.random.default_rng(SEED)
    out: list[tuple[str, Path, dict[str, float]]] = []
    for arm, path in (("planar2", PLANAR), ("6dof", SIX_DOF), ("7dof", SEVEN_DOF)):
        out.append((arm, path, {}))
        for key, values in OAT.items():
            for v in values:
                out.append((arm, path, {key: v}))
        keys = list(RANDOM)
        for _ in range(N_RANDOM):
            chosen = rng.choice(len(keys), size=3, replace=False)
            fac = {}
            for i in chosen:
                lo, hi = RANDOM[keys[i]]
                fac[keys[i]] = float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
            out.append((arm, path, fac))
    return out


def simulated_outcome(result: Any) -> str:
    """``diverged``, ``chattering`` or ``bounded`` (see the module docstring)."""
    if result.status == "diverged" or "singular" in (result.message or ""):
        return "diverged"
    m = result.metrics
    if not math.isfinite(m.get("max_error", math.inf)) or m["max_error"] > LOST_E:
        return "diverged"
    u = result.signal("u")
    if len(u) >= 64:
        a = [float(np.abs(w).max()) for w in np.array_split(u, 8)]
        if a[7] > GROWTH * a[3] and a[7] > a[6] > a[5]:
            return "diverged"
    half = u[len(u) // 2 :]
    du = np.diff(half, axis=0)
    span = np.ptp(half, axis=0) + 1e-300
    big = np.abs(du) > 1e-3 * span
    flips = (du[1:] * du[:-1] < 0) & big[1:] & big[:-1]
    if len(flips) and float(flips.mean(axis=0).max()) > ZIGZAG:
        return "chattering"
    return "bounded"


def run_case(path: Path, overrides: list[str]) -> tuple[Any, str, tuple[float, float], Any]:
    from rlfj.controllers import stability as st
    from rlfj.runner import build, run_scenario
    from rlfj.scenario.load import load_scenario

    scn = load_scenario(path, overrides)
    b = build(scn)
    t0 = time.perf_counter()
    pts = st.operating_points(b)
    t1 = time.perf_counter()
    gains = st.Gains.from_spec(scn.spec.controller, b.plant.n)
    verdict = st.screen(pts, gains, st.loop_of(b), suggest=False)
    t2 = time.perf_counter()
    result = run_scenario(scn, write_outputs=False)
    return verdict, simulated_outcome(result), (t1 - t0, t2 - t1), result


def main(figures: dict[str, Any], verbose: bool = False) -> None:
    all_cases = cases()
    confusion = {p: {s: 0 for s in SIMULATED} for p in PREDICTED}
    per_arm: dict[str, list[int]] = {}
    times: list[tuple[float, float]] = []
    rows = []
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rlfj_bench_stability_") as tmp:
        for arm, path, fac in all_cases:
            ov = _overrides(path, fac, Path(tmp))
            verdict, outcome, t_screen, result = run_case(path, ov)
            times.append(t_screen)
            confusion[verdict.level][outcome] += 1
            agree = (verdict.level == "unstable") == (outcome == "diverged")
            per_arm.setdefault(arm, [0, 0])
            per_arm[arm][0] += int(agree)
            per_arm[arm][1] += 1
            rows.append((arm, fac, verdict, outcome, result))
            if verbose or not agree:
                print(
                    f"  {'  ' if agree else '!!'} {arm:7s} {fac} -> predicted {verdict.level} "
                    f"(rho {verdict.rho:.5g}, growth {verdict.growth_per_s:.3g}/s, inside "
                    f"{verdict.rho_inside:.5g}, ka {verdict.rho_ka:.5g}), simulated {outcome} "
                    f"({result.status}, "
                    f"max|e| {result.metrics.get('max_error', math.nan):.3g}, max|u| "
                    f"{result.metrics.get('max_abs_u', math.nan):.3g})",
                    flush=True,
                )
    n = len(rows)
    agree2 = sum((r[2].level == "unstable") == (r[3] == "diverged") for r in rows)
    agree3 = sum(
        {"stable": "bounded", "chattering": "chattering", "unstable": "diverged"}[r[2].level]
        == r[3]
        for r in rows
    )
    record(figures, "stability_cases", n, f"cases on 3 arms, {DURATION_S:g} s simulated each")
    record(
        figures,
        "stability_prediction_agreement",
        agree2 / n,
        "predicted unstable <=> simulated diverged (target >= 0.95)",
    )
    record(
        figures,
        "stability_prediction_agreement_3class",
        agree3 / n,
        "stable/chattering/unstable against bounded/chattering/diverged",
    )
    held = [r for r in rows if r[3] != "diverged"]
    record(
        figures,
        "false_unstable_rate_dev",
        sum(r[2].level == "unstable" for r in held) / len(held) if held else None,
        "runs that did not diverge, predicted unstable (these cases)",
    )
    for arm, (a, m) in per_arm.items():
        record(figures, f"stability_agreement_{arm}", a / m, f"{m} cases")
    t_pts = np.array([t[0] for t in times]) * 1e3
    t_scr = np.array([t[1] for t in times]) * 1e3
    record(
        figures,
        "stability_screen_ms",
        float(np.median(t_scr)),
        "median time to screen one candidate on its operating points (no suggestions)",
    )
    record(figures, "stability_screen_ms_max", float(t_scr.max()), "slowest screen")
    record(
        figures,
        "stability_points_ms",
        float(np.median(t_pts)),
        "median time to form the operating points (once per arm and path)",
    )
    figures["stability_confusion"] = confusion
    print("confusion (rows predicted, columns simulated):")
    print(f"  {'':12s}" + "".join(f"{s:>12s}" for s in SIMULATED))
    for p in PREDICTED:
        print(f"  {p:12s}" + "".join(f"{confusion[p][s]:12d}" for s in SIMULATED))
    print(f"  ({time.perf_counter() - t_all:.0f} s in all)")


if __name__ == "__main__":
    from benchmarks.common import write_json

    figs: dict[str, Any] = {}
    main(figs, verbose="-v" in sys.argv)
    write_json(figs)
