"""How well the stability analysis predicts runs on arms and joints it was not developed on.

The analysis over the path (:func:`rlfj.controllers.stability.analyze`) and ``rlfj init``'s
controller for the user's joints were developed on the planar demo, the iiwa14 scenarios
(``bench_stability.py``), the SO-100 with soft joints, the UR5 with stiff joints and the Panda
(``tests/user_joints.py``). This benchmark holds those out: other arms of the corpus
(example-robot-data: the SO-101, UR3, UR10, xArm7, Kinova Gen2, Z1; 5 to 7 joints) and a
2-joint arm, with joint sets drawn per case from a seed (soft, medium,
stiff: link-side modes of 2-6, 6-20, 20-60 Hz; reflected rotor inertia 0.2-5 times the link's;
damping 1-30 % of critical for the rotor-link mode), the controller from ``init`` for them,
and half the cases with beta, k_a and gamma scaled at random (so that both outcomes occur).

Each case is screened before it runs, then simulated for ``DURATION_S``; the outcome is
``bench_stability.simulated_outcome`` (diverged, chattering, bounded). Figures:
``stability_prediction_agreement`` (predicted unstable <=> diverged; also as
``stability_prediction_agreement_heldout``; ``bench_stability``'s figure on its own cases is
kept as ``stability_prediction_agreement_dev``) and ``false_unstable_rate`` (runs that did not
diverge, predicted unstable).

Measured (December 2026, 2 s each): the first draw (seed 27, 42 cases) 0.929 (39 of 42),
false_unstable_rate 0 (0 of 6 runs that did not diverge); the second draw (seed 2027, 84 cases,
174 s) 0.964 (81 of 84), false_unstable_rate 0 (0 of 12); both, 0.952 (120 of 126), 0 of 18.
The misses diverged with a small growth over the path (0.02-0.3 1/s in the first draw: a
marginal linearisation the runs left). Most cases diverge (102 of 126): ``init``'s controller
before ``tune`` often does not hold these arms, so the set has few bounded runs, and the
false_unstable_rate rests on 18 of them.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.bench_stability import simulated_outcome  # noqa: E402
from benchmarks.common import ROBOTS, record  # noqa: E402

DURATION_S = 2.0
#: the draws of cases, (seed, cases per arm): the first held-out set, and a second, larger
#: draw measured after it (neither was used to develop the analysis or its threshold)
DRAWS = ((27, 6), (2027, 12))
#: arm -> (URDF under example-robot-data's robots/ or rlfj's robots/, frame)
ARMS = {
    "so101": ("so_arm_description/urdf/so101.urdf", None),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", None),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None),
    "kinova": ("kinova_description/robots/kinova.urdf", None),
    "z1": ("z1_description/urdf/z1.urdf", None),
    "planar2": (str(ROBOTS / "planar2.urdf"), None),
}
KINDS = ("soft", "medium", "stiff")


def _share() -> Path:
    import importlib.metadata

    return Path(
        importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data"
        )
    )


def _joints(rng: np.random.Generator, names: list[str], inertia: np.ndarray, kind: str) -> dict:
    """A joint set of ``kind`` for the joints ``names`` (link inertias I at the initial pose):
    the reflected rotor B = r I with r drawn from 0.2-5 (a gear's r^2 J_m against the link),
    the stiffness K = I (2 pi f)^2 with the link-side mode f drawn from 2-6 Hz (soft), 6-20 Hz
    (medium) or 20-60 Hz (stiff), damping 1-30 % of critical for the rotor-link mode."""
    lo, hi = {"soft": (2.0, 6.0), "medium": (6.0, 20.0), "stiff": (20.0, 60.0)}[kind]
    out: dict[str, Any] = {}
    for name, inn in zip(names, inertia, strict=True):
        inn = max(float(inn), 1e-6)
        f = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        K = inn * (2 * math.pi * f) ** 2
        B = inn * float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
        mu = 1.0 / (1.0 / B + 1.0 / inn)
        zeta = float(rng.uniform(0.01, 0.3))
        D = 2.0 * zeta * math.sqrt(K * mu)
        out[name] = {"stiffness": K, "damping": D, "rotor_inertia": B}
    return out


def cases() -> list[tuple[str, str, int, dict[str, float]]]:
    """(arm, kind, seed, gain factors) of every case, fixed by :data:`DRAWS`."""
    out = []
    for seed, per_arm in DRAWS:
        rng = np.random.default_rng(seed)
        for arm in ARMS:
            for i in range(per_arm):
                kind = KINDS[i % len(KINDS)]
                fac: dict[str, float] = {}
                if i >= per_arm // 2:
                    fac = {
                        "beta": float(np.exp(rng.uniform(np.log(0.03), np.log(30.0)))),
                        "ka": float(np.exp(rng.uniform(np.log(0.1), np.log(30.0)))),
                        "gamma": float(np.exp(rng.uniform(np.log(0.5), np.log(2.0)))),
                    }
                out.append((arm, kind, int(rng.integers(1 << 30)), fac))
    return out


def build_case(arm: str, kind: str, seed: int, fac: dict[str, float], tmp: Path) -> Path:
    """The scenario of one case: init's scaffold with the drawn joints, the gains scaled."""
    from rlfj.scenario.init import scaffold, to_yaml
    from rlfj.scenario.schema import JointParams

    share = _share()
    rel, frame = ARMS[arm]
    urdf = Path(rel) if Path(rel).is_absolute() else share / "robots" / rel
    pk = {"example-robot-data": share}
    probe = scaffold(urdf, pk, frame=frame)
    rng = np.random.default_rng(seed)
    joints = _joints(rng, list(probe.model.joint_names), probe.link_inertia, kind)
    sc = scaffold(
        urdf,
        pk,
        frame=frame,
        joints={k: JointParams(**v) for k, v in joints.items()},
        joints_source=f"{kind} joints, seed {seed}",
    )
    d = sc.data
    g = d["controller"]["gains"]
    if "beta" in fac:
        g["beta"] = [float(b) * fac["beta"] for b in g["beta"]]
    if "ka" in fac:
        g["ka"] = float(g["ka"]) * fac["ka"]
        g["b"] = float(g["b"]) * fac["ka"]
    if "gamma" in fac:
        g["gamma"] = float(g["gamma"]) * fac["gamma"]
    d["simulation"]["duration"] = DURATION_S
    d["criteria"] = [c for c in d["criteria"] if c["type"] != "error_ball"]
    path = tmp / f"{arm}_{kind}_{seed}.yaml"
    path.write_text(to_yaml(sc).split("name:", 1)[0] + yaml.safe_dump(d, sort_keys=False))
    return path


def main(figures: dict[str, Any], verbose: bool = False) -> None:
    from rlfj.controllers import stability as st
    from rlfj.runner import build, run_scenario
    from rlfj.scenario.load import load_scenario

    rows = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rlfj_bench_prediction_") as tmp:
        for arm, kind, seed, fac in cases():
            try:
                path = build_case(arm, kind, seed, fac, Path(tmp))
                scn = load_scenario(path)
                verdict = st.analyze(build(scn), suggest=False)
                result = run_scenario(scn, write_outputs=False)
            except Exception as exc:  # noqa: BLE001 - a case that cannot be built is reported
                print(f"  -- {arm} {kind} {fac}: not run: {exc}".splitlines()[0], flush=True)
                continue
            outcome = simulated_outcome(result)
            rows.append((arm, kind, fac, verdict, outcome, result))
            agree = (verdict.level == "unstable") == (outcome == "diverged")
            if verbose or not agree:
                print(
                    f"  {'  ' if agree else '!!'} {arm:7s} {kind:6s} {fac} -> predicted "
                    f"{verdict.level} (path growth {verdict.growth_path_per_s:.4g}/s over "
                    f"{verdict.duration_s:g} s, local "
                    f"{verdict.local_level} {verdict.growth_per_s:.3g}/s), simulated {outcome} "
                    f"({result.status}, max|e| {result.metrics.get('max_error', math.nan):.3g})",
                    flush=True,
                )
    n = len(rows)
    agree = sum((r[3].level == "unstable") == (r[4] == "diverged") for r in rows)
    held = [r for r in rows if r[4] != "diverged"]
    false_unstable = sum(r[3].level == "unstable" for r in held)
    passed = [r for r in rows if r[5].status == "passed"]
    record(figures, "stability_heldout_cases", n, f"held-out cases, {DURATION_S:g} s each")
    if "stability_prediction_agreement" in figures:  # bench_stability's, on its own cases
        figures["stability_prediction_agreement_dev"] = figures["stability_prediction_agreement"]
    record(
        figures,
        "stability_prediction_agreement",
        agree / n if n else None,
        "held-out arms and joints: predicted unstable <=> diverged (target >= 0.95)",
    )
    figures["stability_prediction_agreement_heldout"] = figures["stability_prediction_agreement"]
    record(
        figures,
        "false_unstable_rate",
        false_unstable / len(held) if held else None,
        "held-out runs that did not diverge, predicted unstable (target <= 0.02)",
    )
    record(
        figures,
        "false_unstable_rate_passed",
        sum(r[3].level == "unstable" for r in passed) / len(passed) if passed else None,
        "held-out runs that passed their criteria, predicted unstable",
    )
    conf: dict[str, dict[str, int]] = {}
    for r in rows:
        conf.setdefault(r[3].level, {}).setdefault(r[4], 0)
        conf[r[3].level][r[4]] += 1
    figures["stability_heldout_confusion"] = conf
    print(f"  confusion (predicted -> simulated): {conf}")
    print(f"  ({time.perf_counter() - t0:.0f} s in all)")


if __name__ == "__main__":
    from benchmarks.common import write_json

    figs: dict[str, Any] = {}
    main(figs, verbose="-v" in sys.argv)
    if "--no-write" not in sys.argv:
        write_json(figs)
