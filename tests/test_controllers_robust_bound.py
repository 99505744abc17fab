"""The post-run check of the robust gain: f_m estimated from the log (rlfj.controllers.robust_bound)
against a rotor integrated in closed form, against f_m's definition evaluated from the plant's own
signals, and the findings it puts in summary.json."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from rlfj.controllers.robust_bound import estimate_f_m, robust_bound
from rlfj.controllers.theory import theory_check
from rlfj.runner import run_scenario
from rlfj.scenario.load import load_scenario, load_scenario_text

from .conftest import ROBOTS, SCENARIOS

B_ROT, K_HAT = 0.05, 100.0
J_M = B_ROT / K_HAT


def _F(t):
    """Antiderivative of f_m(t) = 14 + 3 sin(2 t) + 40 exp(-t / 0.01) (two joints: f_m, -f_m/2)."""
    F = 14.0 * t - 1.5 * np.cos(2.0 * t) - 0.4 * np.exp(-t / 0.01)
    return np.stack([F, -0.5 * F], axis=1)


def _rotor(n=4000, Tc=1e-4, b=30.0, eps=0.05, ka=2.0, f0=(10.0, 0.0)):
    """J_m s_dot = f_m(t) - u with u = f0 + b sat(s/eps) + ka s held over each period: s is
    integrated exactly (closed-form integral of f_m), so the exact mean of f_m over each period is
    known. b/eps is large enough that u chatters from sample to sample."""
    t = np.arange(n + 1) * Tc
    F = _F(t)
    s = np.zeros((n + 1, 2))
    u = np.zeros((n + 1, 2))
    s[0] = [-3.0, 2.0]
    for k in range(n + 1):
        u[k] = np.asarray(f0) + b * np.clip(s[k] / eps, -1, 1) + ka * s[k]
        if k < n:
            s[k + 1] = s[k] + ((F[k + 1] - F[k]) - u[k] * Tc) / J_M
    mean_f_m = np.diff(F, axis=0) / Tc
    return t, s, u, mean_f_m


def test_the_estimate_is_the_exact_mean_of_f_m_over_each_period_even_with_a_chattering_u():
    t, s, u, mean_f_m = _rotor()
    assert np.abs(np.diff(u[:, 0])).max() > 20.0  # u chatters by about 2b
    est = estimate_f_m(t, s, u, np.full(2, B_ROT), np.full(2, K_HAT))
    np.testing.assert_allclose(est, mean_f_m, rtol=1e-9, atol=1e-7)
    # the period's mean, not u: a mis-aligned u (u[k+1]) would be off by the chattering
    wrong = J_M * np.diff(s, axis=0) / np.diff(t)[:, None] + u[1:]
    assert np.abs(wrong - mean_f_m).max() > 10.0


def test_the_check_against_hand_computed_bounds_of_f_m():
    t, s, u, mean_f_m = _rotor()
    f0 = np.array([10.0, 0.0])
    dev = (mean_f_m - f0) ** 2
    # by hand: joint 1 peaks at the start, f_m(0) = 14 + 40 = 54 -> (54 - 10)^2 = 1936 (the
    # first period's mean is a little less); joint 2 is -f_m/2: (-27)^2 = 729
    assert dev[:, 0].max() == pytest.approx(1936.0, rel=0.01)
    assert dev[:, 1].max() == pytest.approx(729.0, rel=0.01)
    rb = robust_bound(
        t, s, u, rotor_inertia=[B_ROT] * 2, k_hat=K_HAT, f_0=f0, b=[1000.0, 800.0],
        joint_names=["j1", "j2"],
    )  # fmt: skip
    np.testing.assert_allclose(rb.dev_sq_max, dev.max(axis=0), rtol=1e-9)
    assert rb.worst_time.tolist() == [0.0, 0.0]
    assert rb.held.tolist() == [False, True]
    # joint 1 fails while (f_m - 10)^2 > 1000, i.e. f_m > 41.6: 40 exp(-t/0.01) > 27.6 + ...,
    # solved by hand with the sinusoid's small share: about t = 0.0037 s
    f = lambda tt: 14 + 3 * math.sin(2 * tt) + 40 * math.exp(-tt / 0.01) - 10 - math.sqrt(1000)  # noqa: E731
    lo, hi = 0.0, 0.1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    assert rb.held_after[0] == pytest.approx(lo, abs=2e-4)
    assert rb.held_after[1] == 0.0
    findings = rb.findings()
    assert [(f.check, f.level, f.joint) for f in findings] == [
        ("robust_gain", "warning", "j1"),
        ("robust_gain", "ok", "j2"),
    ]
    assert findings[0].value == 1000.0 and findings[0].limit == pytest.approx(dev[:, 0].max())
    assert "did not hold" in findings[0].message and "held throughout" in findings[1].message


def _demo(duration=1.0, **gains):
    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["robot"]["urdf"] = str(ROBOTS / "planar2.urdf")
    data["simulation"]["duration"] = duration
    data["controller"]["gains"].update(gains)
    data["criteria"] = [{"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 1e4}]
    return load_scenario_text(yaml.safe_dump(data), SCENARIOS / "robust.yaml")


def test_on_the_demo_the_estimate_equals_f_m_from_its_definition_with_the_plant_signals():
    """f_m = (B/K_hat)(T_d_dd + lambda E_dot) + B theta_dd + tau_J, from the plant's theta_dot,
    tau_J and B and the controller's T_d_dot, E; over one physics step (the demo runs the
    controller at the physics rate) the rotor's semi-implicit Euler step makes the period's mean
    exact: B (phi_dot[k+1] - phi_dot[k]) / dt = u[k] - tau_J[k]."""
    result = run_scenario(_demo(duration=0.5), write_outputs=False)
    assert result.status == "passed"
    t = result.t
    dt = np.diff(t)[:, None]
    lam = 50.0
    d = lambda name: np.diff(result.signal(name), axis=0) / dt  # noqa: E731
    by_definition = (
        (B_ROT / K_HAT) * (d("T_d_dot") + lam * d("E"))
        + B_ROT * d("theta_dot")
        + result.signal("tau_J")[:-1]
    )
    est = estimate_f_m(t, result.signal("s"), result.signal("u"), [B_ROT] * 2, [K_HAT] * 2)
    scale = np.abs(by_definition).max()
    assert scale > 10.0
    np.testing.assert_allclose(est, by_definition, atol=1e-6 * scale)
    # and the summary's finding carries it: the demo's b = 1 is far below (f_m - f_0)^2
    rg = [f for f in result.summary["theory"] if f["check"] == "robust_gain"]
    assert [(f["joint"], f["level"]) for f in rg] == [("j1", "warning"), ("j2", "warning")]
    for i, f in enumerate(rg):
        assert f["value"] == 1.0
        assert f["limit"] == pytest.approx((by_definition[:, i] ** 2).max(), rel=1e-6)
    assert rg[0]["limit"] > 1000.0  # the start-up: |f_m| about 60 N m on j1


def test_before_the_run_the_robust_gain_is_unverified_and_after_it_holds_with_a_large_b():
    spec = load_scenario(SCENARIOS / "planar2_circle.yaml").spec
    plant = {"stiffness": [100.0] * 2, "rotor_inertia": [0.05] * 2, "joint_names": ["j1", "j2"]}
    (pre,) = [f for f in theory_check(spec, plant) if f.check == "robust_gain"]
    assert pre.level == "unverified"
    # b = 1e4 dominates f_m (|f_m| < 100 N m); epsilon = b keeps the boundary-layer gain b/eps = 1
    result = run_scenario(_demo(duration=0.5, b=1e4, epsilon=1e4, ka=0.1), write_outputs=False)
    assert result.status == "passed"
    rg = [f for f in result.summary["theory"] if f["check"] == "robust_gain"]
    assert [f["level"] for f in rg] == ["ok", "ok"]
    assert all(1.0 < f["limit"] < 1e4 for f in rg)


def test_a_long_run_keeps_s_for_the_check():
    """A run past the memory limit keeps only what its checks read: s is among them."""
    result = run_scenario(_demo(duration=0.3), write_outputs=False, memory_limit_mb=0.5)
    assert not result.recorder.keeps_everything
    rg = [f for f in result.summary["theory"] if f["check"] == "robust_gain"]
    assert [f["level"] for f in rg] == ["warning", "warning"]


def _numpy_bound(t, s, u, rotor_inertia, k_hat, f_0, b):
    """robust_bound's statistics by whole-array numpy (the compiled pass's reference)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        fm = estimate_f_m(t, s, u, rotor_inertia, k_hat)
        dev_sq = (fm - f_0) ** 2
    t_start = t[:-1]
    ok = np.isfinite(dev_sq).all(axis=1)
    fm, dev_sq, t_start = fm[ok], dev_sq[ok], t_start[ok]
    if len(fm) == 0:
        return None
    fails = np.maximum(1.0, dev_sq) > b
    period = float(np.median(np.diff(t)))
    held_after = np.zeros(s.shape[1])
    for i in range(s.shape[1]):
        idx = np.flatnonzero(fails[:, i])
        if idx.size:
            last = int(idx[-1])
            held_after[i] = math.nan if last == len(fm) - 1 else float(t_start[last]) + period
    worst = dev_sq.argmax(axis=0)
    return {
        "f_m_min": fm.min(axis=0),
        "f_m_max": fm.max(axis=0),
        "dev_sq_max": dev_sq.max(axis=0),
        "worst_time": t_start[worst],
        "held": ~fails.any(axis=0),
        "held_after": held_after,
        "samples": len(fm),
        "t_end": float(t_start[-1]) + period,
    }


def test_the_compiled_pass_gives_whole_array_numpys_numbers_bit_for_bit():
    """Random logs with ties, zeros of both signs, repeated times and non-finite periods, read
    through strided views of one record as a run's are."""
    rng = np.random.default_rng(7)
    for _ in range(400):
        n_rows, n = int(rng.integers(2, 40)), int(rng.integers(1, 4))
        t = np.round(np.cumsum(rng.choice([0.0, 0.1, 0.25], n_rows)), 2)
        record = np.round(rng.normal(size=(n_rows, 2 * n + 3)), int(rng.integers(0, 3)))
        for _ in range(int(rng.integers(0, 4))):
            record[rng.integers(n_rows), rng.integers(2 * n + 3)] = rng.choice(
                [np.nan, np.inf, -np.inf, 0.0, -0.0, 1e200]
            )
        if rng.random() < 0.3:  # a finite log whose f_m is zero somewhere, of either sign
            record[np.isfinite(record).all(axis=1) == 0] = 1.0
            record[:, 2 + n] = np.where(rng.random(n_rows) < 0.5, 0.0, -0.0)
            record[:, 1] = 0.0
        s, u = record[:, 1 : 1 + n], record[:, 2 + n : 2 + 2 * n]
        args = dict(
            rotor_inertia=rng.uniform(0.5, 2.0, n),
            k_hat=float(rng.choice([1.0, 2.0])),
            f_0=np.round(rng.normal(size=n), 1),
            b=float(rng.choice([1.0, 2.0, 50.0])),
        )
        ref = _numpy_bound(t, s, u, **args)
        try:
            with np.errstate(divide="ignore"):
                rb = robust_bound(t, s, u, joint_names=[str(i) for i in range(n)], **args)
        except ValueError:
            assert ref is None
            continue
        assert ref is not None
        for key, want in ref.items():
            got = getattr(rb, key)
            assert np.asarray(got).tobytes() == np.asarray(want).tobytes(), key


def test_the_median_step_is_numpys_median_of_the_steps():
    """A log's steps (a period and its roundings, repeated times, irregular ones, more distinct
    values than the table holds, a non-finite time) give np.median(np.diff(t)) exactly."""
    from rlfj.controllers.robust_bound import median_step

    rng = np.random.default_rng(11)
    for k in range(3000):
        n = int(rng.integers(2, 80))
        kind = k % 4
        if kind == 0:
            t = np.arange(n) * rng.choice([1e-4, 2e-4, 0.1, 1.0 / 3.0])
        elif kind == 1:
            t = np.cumsum(rng.choice([0.1, 0.2, 0.3, 0.0], n))
        elif kind == 2:
            t = np.sort(rng.uniform(0.0, 10.0, n))
        else:
            t = np.cumsum(rng.choice([1e-4, np.nextafter(1e-4, 1.0), 2e-4], n))
            if rng.random() < 0.2:
                t[rng.integers(n)] = rng.choice([np.nan, np.inf])
        with np.errstate(invalid="ignore"):
            want = float(np.median(np.diff(t)))
            got = median_step(t)
        assert repr(got) == repr(want)
