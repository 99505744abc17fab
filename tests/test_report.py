"""The run report: rendered from run.mcap alone, values checked against an independent evaluation
of the logged signals, self-contained, and loaded in headless Chromium (no console errors, a
screenshot that is not blank)."""

from __future__ import annotations

import fcntl
import html
import json
import os
import re
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from rlfj.errors import LogError
from rlfj.outputs.io import read_log, read_run
from rlfj.outputs.report import Section, render_report, report_run
from rlfj.outputs.report.plots import decimate
from rlfj.runner import run_scenario
from tests.conftest import write_scenario

AFTER_S = 0.3
RADIUS = 0.002
U_MAX = 1000.0
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
]


# -- fixtures -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_yaml() -> dict:
    import yaml

    from tests.conftest import SCENARIOS

    data = yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())
    data["simulation"]["duration"] = 0.5
    data["criteria"] = [
        {"name": "tracking", "type": "error_ball", "after": AFTER_S, "radius": RADIUS},
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": U_MAX},
    ]
    data["outputs"] = {"mcap": {"rate_hz": None}}  # every control sample: the log alone decides
    return data


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, short_yaml) -> Path:
    """A real 0.5 s planar run; its summary and reports deleted, then re-rendered from the log."""
    tmp = tmp_path_factory.mktemp("report")
    result = run_scenario(write_scenario(tmp, short_yaml), out_dir=tmp / "run")
    out = tmp / "run"
    assert (out / "report.html").is_file() and (out / "report.md").is_file()  # the runner's
    for name in ("summary.json", "report.html", "report.md"):
        (out / name).unlink()
    html_path, md_path = render_report(out)
    assert (html_path, md_path) == (out / "report.html", out / "report.md")
    (out / "expected_sha256").write_text(result.scenario.sha256)
    return out


@pytest.fixture(scope="module")
def page(run_dir) -> str:
    return (run_dir / "report.html").read_text()


@pytest.fixture(scope="module")
def md(run_dir) -> str:
    return (run_dir / "report.md").read_text()


@pytest.fixture(scope="module")
def independent(run_dir) -> dict:
    """The verdict computed here, with numpy, from the logged signals."""
    frame = read_run(run_dir / "run.mcap")
    t = frame.index.to_numpy()
    e = frame["e_norm"].to_numpy()
    win = t >= AFTER_S - 1e-9
    k = int(np.argmax(e[win]))
    u = np.abs(frame[[c for c in frame.columns if c.startswith("u.")]].to_numpy()).max(axis=1)
    ku = int(np.argmax(u))
    tracking = {"value": e[win][k], "limit": RADIUS, "worst": t[win][k]}
    tracking["margin"] = RADIUS - tracking["value"]
    torque = {"value": u[ku], "limit": U_MAX, "worst": t[ku], "margin": U_MAX - u[ku]}
    passed = tracking["value"] <= RADIUS and torque["value"] <= U_MAX
    return {
        "tracking": tracking,
        "torque": torque,
        "status": "passed" if passed else "failed",
        "rms_error": float(np.sqrt(np.mean(e**2))),
        "max_error": float(e.max()),
        "final_error": float(e[-1]),
        "max_abs_u": float(u.max()),
    }


def _row(page: str, attr: str, key: str) -> str:
    m = re.search(rf'<tr[^>]*{attr}="{re.escape(key)}"[^>]*>(.*?)</tr>', page, re.S)
    assert m, f"no table row with {attr}={key!r}"
    return m.group(1)


def _values(row: str) -> list[float]:
    return [float(v) for v in re.findall(r'data-value="([^"]*)"', row)]


# -- a decimated log ------------------------------------------------------------------------------
def test_a_decimated_log_reports_the_runs_own_full_rate_verdict(tmp_path, short_yaml):
    """With run.mcap at 500 Hz of a 10 kHz run, the report (the writer's, and `rlfj report`'s
    from the log) shows the criteria and metrics evaluated on every control sample (numpy on
    the run's full record here), and says so; the log holds every 20th sample."""
    data = {**short_yaml, "outputs": {"mcap": {"rate_hz": 500.0}, "rrd": {"enabled": False}}}
    result = run_scenario(write_scenario(tmp_path, data), out_dir=tmp_path / "run")
    out = tmp_path / "run"
    t = result.t
    e = result.signal("e_norm")[:, 0]
    win = t >= AFTER_S - 1e-9
    full_tracking = float(e[win].max())
    frame = read_run(out / "run.mcap")
    logged = frame.index.to_numpy()
    np.testing.assert_array_equal(logged, t[::20])
    assert float(frame["e_norm"].to_numpy()[logged >= AFTER_S - 1e-9].max()) <= full_tracking
    assert not (out / "run.rrd").exists()
    for _ in range(2):  # the writer's report, then `rlfj report`'s from the log
        page = (out / "report.html").read_text()
        (value, *_rest) = _values(_row(page, "data-criterion", "tracking"))
        assert value == full_tracking
        (rms,) = _values(_row(page, "data-metric", "rms_error"))
        assert rms == pytest.approx(float(np.sqrt(np.mean(e**2))), rel=1e-12)
        assert "evaluated on every control sample (10000 Hz)" in page
        render_report(out)


# -- content --------------------------------------------------------------------------------------
def test_criteria_in_html_equal_an_independent_evaluation(page, independent):
    for name in ("tracking", "torque"):
        exp = independent[name]
        value, limit, margin, worst = _values(_row(page, "data-criterion", name))
        assert value == exp["value"] and limit == exp["limit"] and worst == exp["worst"], name
        assert margin == pytest.approx(exp["margin"], rel=0, abs=1e-15), name
        row = _row(page, "data-criterion", name)
        assert f">{exp['value']:.4g}<" in row and f">{exp['margin']:+.4g}<" in row
    status = re.search(r'data-status="([a-z]+)"', page).group(1)
    assert status == independent["status"]


def test_metrics_in_html_equal_an_independent_evaluation(page, independent):
    for key in ("rms_error", "max_error", "final_error", "max_abs_u"):
        (value,) = _values(_row(page, "data-metric", key))
        assert value == pytest.approx(independent[key], rel=1e-12), key


def test_markdown_summary_is_short_and_matches(md, independent):
    lines = md.splitlines()
    assert len(lines) <= 30 and len(md) < 3000
    assert "![" not in md and "<img" not in md and "<svg" not in md
    label = independent["status"].upper()
    assert lines[0].startswith("### ") and lines[0].endswith(f"planar2_circle: {label}")
    for name in ("tracking", "torque"):
        exp = independent[name]
        (row,) = [ln for ln in lines if ln.startswith(f"| {name} |")]
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[3:7] == [
            f"{exp['value']:.4g}",
            f"{exp['limit']:.4g}",
            f"{exp['margin']:+.4g}",
            f"{exp['worst']:.6g}",
        ]
    assert f"max ‖e‖ {independent['max_error']:.4g}" in md
    assert "**Events:** 0" in md


def test_html_has_header_plots_events_and_yaml(run_dir, page):
    sha = (run_dir / "expected_sha256").read_text()
    assert f"<dd>{sha}</dd>" in page
    assert "<h1>planar2_circle " in page and "rlfj 0.1.0" in page and "dartpy" in page
    for key in ("path", "error", "u", "E", "gains"):
        assert re.search(rf'<figure class="{key}" id="plot-{key}"><figcaption>.*?<svg ', page)
    assert "No events." in page
    m = re.search(r"<details><summary>[^<]*</summary><pre>(.*?)</pre></details>", page, re.S)
    assert m and "name: planar2_circle" in html.unescape(m.group(1))
    assert "duration: 0.5" in html.unescape(m.group(1))


def test_html_is_self_contained(page):
    refs = re.findall(r'\b(?:src|href|xlink:href)\s*=\s*["\']([^"\']*)', page, re.I)
    assert refs, "expected internal SVG references"
    external = [r for r in refs if not (r.startswith("#") or r.startswith("data:"))]
    assert external == []
    assert not re.search(r"(src|href)\s*=\s*[\"']?\s*https?://", page, re.I)
    assert "<script" not in page.lower() and "@import" not in page
    assert set(re.findall(r"url\(([^)]*)\)", page)) and all(
        u.startswith("#") for u in re.findall(r"url\(([^)]*)\)", page)
    )  # only the SVG clip paths
    assert "<metadata>" not in page  # matplotlib's Dublin Core block (with its URLs) is dropped


def test_no_temporary_files_left(run_dir):
    assert sorted(p.name for p in run_dir.iterdir() if p.name.startswith(".")) == []


def test_decimate_keeps_extremes_and_order():
    t = np.arange(60_000) * 1e-4
    y = np.sin(20 * t)
    y[12_345], y[54_321], y[777] = 5.0, -4.0, np.nan
    td, yd = decimate(t, y, 2000)
    assert len(td) <= 2000 and np.all(np.diff(td) > 0)
    assert yd.max() == 5.0 and yd.min() == -4.0 and np.isfinite(yd).all()
    assert td[yd.argmax()] == t[12_345]
    ts, ys = decimate(t[:100], y[:100], 2000)
    assert np.array_equal(ts, t[:100]) and np.array_equal(ys, y[:100])


# -- section hook ---------------------------------------------------------------------------------
def test_extra_sections_are_rendered_and_failures_contained(tmp_path, run_dir):
    out = tmp_path / "copy"
    out.mkdir()
    shutil.copy(run_dir / "run.mcap", out / "run.mcap")

    def check(run):
        assert run.controller_type == "colbaugh_gallegos"
        gamma = run.scenario["controller"]["gains"]["gamma"]
        return [Section("Theory check", f"<p>gamma = {gamma}</p>", f"gamma = {gamma}", "ok")]

    def broken(run):
        raise RuntimeError("no theory today")

    html_path, md_path = render_report(out, sections=[check, broken])
    page, md = html_path.read_text(), md_path.read_text()
    assert '<section class="extra section-ok"><h2>Theory check</h2><p>gamma = 20.0</p>' in page
    assert "**Theory check:** gamma = 20.0" in md
    assert "no theory today" in page and "RuntimeError" in md


# -- unusual logs ---------------------------------------------------------------------------------
def test_diverged_run_is_rendered_and_says_so(tmp_path, planar_yaml):
    planar_yaml["robot"]["joints"]["default"]["stiffness"] = 1.0e12
    planar_yaml["simulation"]["duration"] = 1.0
    out = tmp_path / "div"
    result = run_scenario(write_scenario(tmp_path, planar_yaml), out_dir=out, report=False)
    assert result.status == "diverged"
    html_path, md_path = render_report(out)
    page, md = html_path.read_text(), md_path.read_text()
    assert 'data-status="diverged"' in page and "DIVERGED" in md.splitlines()[0]
    assert "The run stopped early (diverged)" in page and "stopped early (diverged)" in md
    assert "non-finite" in page  # the run's own message, from the outcome record
    events = read_log(out / "run.mcap").events  # the loop does not always log an event
    assert page.count('<tr data-kind="diverged">') == len(events)
    assert f"**Events:** {len(events)}" in md


def test_damaged_log_raises_and_renders_with_recover(tmp_path, run_dir):
    out = tmp_path / "cut"
    out.mkdir()
    data = (run_dir / "run.mcap").read_bytes()
    (out / "run.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match=r"run\.mcap: damaged MCAP log"):
        render_report(out)
    assert not (out / "report.html").exists()
    with pytest.warns(UserWarning, match="recovered"):
        html_path, md_path = render_report(out, recover=True)
    page, md = html_path.read_text(), md_path.read_text()
    assert 'data-status="interrupted"' in page
    assert "The log is damaged" in page and "no outcome record" in md


def test_the_cli_words_its_own_flag_for_a_damaged_log(tmp_path, run_dir):
    from click.testing import CliRunner

    from rlfj.cli import cli

    out = tmp_path / "cut"
    out.mkdir()
    data = (run_dir / "run.mcap").read_bytes()
    (out / "run.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError) as err:
        render_report(out)
    assert err.value.option == "recover" and "--recover" not in str(err.value)
    res = CliRunner().invoke(cli, ["report", str(out)])
    assert res.exit_code == 2
    assert res.output == f"error: {err.value} (CLI: --recover)\n"
    assert res.output.endswith("read them with recover=True (CLI: --recover)\n")


def test_criteria_the_log_cannot_answer_fail_with_a_notice(run_dir):
    log = read_log(run_dir / "run.mcap")
    specs = json.loads(log.metadata["rlfj.criteria"]["criteria"])
    specs += [
        {"name": "ghost", "type": "signal_bound", "signal": "nope", "max_abs": 1.0},
        {"name": "future", "type": "from_a_newer_rlfj", "limit": 1.0},
    ]
    log.metadata["rlfj.criteria"] = {"criteria": json.dumps(specs)}
    run = report_run(log)
    by = {c.name: c for c in run.criteria}
    assert by["tracking"].value is not None
    assert by["ghost"].value is None and not by["ghost"].passed and by["ghost"].limit == 1.0
    assert by["future"].value is None and not by["future"].passed
    assert run.status == "failed"
    assert any("'ghost'" in n and "'nope'" in n for n in run.notices)
    assert any("'future'" in n and "from_a_newer_rlfj" in n for n in run.notices)


def test_missing_log_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match=r"run\.mcap: no run log"):
        render_report(tmp_path)


# -- the browser ----------------------------------------------------------------------------------
def _chromium() -> str:
    exe = shutil.which("chromium")
    assert exe, "chromium is not installed: run `bash tests/setup_system.sh` (make test does)"
    return exe


class DevTools:
    """A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe`` (stdlib only):
    chromium reads NUL-terminated JSON commands on fd 3 and writes replies/events on fd 4."""

    def __init__(self, profile: Path):
        cmd_r, self._cmd_w = os.pipe()
        self._out_r, out_w = os.pipe()
        # duplicate above the low numbers so the dup2 to 3 and 4 cannot clobber each other
        hi_r, hi_w = fcntl.fcntl(cmd_r, fcntl.F_DUPFD, 10), fcntl.fcntl(out_w, fcntl.F_DUPFD, 10)
        os.close(cmd_r)
        os.close(out_w)

        def child() -> None:
            os.dup2(hi_r, 3)
            os.dup2(hi_w, 4)

        self.proc = subprocess.Popen(
            [_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
             "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), preexec_fn=child,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        os.close(hi_r)
        os.close(hi_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def _next(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("no reply from chromium")
            ready, _, _ = select.select([self._out_r], [], [], left)
            if ready:
                chunk = os.read(self._out_r, 1 << 20)
                if not chunk:
                    raise EOFError("chromium closed the DevTools pipe")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return json.loads(raw)

    def wait_for(self, pred, timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            msg = self._next(deadline)
            if "method" in msg:
                self.events.append(msg)
            if pred(msg):
                return msg

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        msg: dict = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        i = self._id
        reply = self.wait_for(lambda m: m.get("id") == i)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply["result"]

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except Exception:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        os.close(self._cmd_w)
        os.close(self._out_r)


def load_page(path: Path, profile: Path, expression: str | None = None) -> tuple[list[str], dict]:
    """Open ``path``; return the console/exception/log problems and a few DOM facts (with
    ``expression``, a JavaScript expression that gives JSON text, its value as ``"extra"``)."""
    dt = DevTools(profile)
    try:
        target = dt.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        sid = dt.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime", "Log", "Page"):
            dt.call(f"{domain}.enable", session=sid)
        dt.call("Page.navigate", {"url": path.resolve().as_uri()}, session=sid)
        dt.wait_for(
            lambda m: m.get("method") == "Page.loadEventFired" and m.get("sessionId") == sid
        )
        facts = dt.call(
            "Runtime.evaluate",
            {
                "expression": "JSON.stringify({svgs: document.querySelectorAll('figure svg')"
                ".length, rows: document.querySelectorAll('table.criteria tr').length, "
                "height: document.body.scrollHeight, title: document.title})",
                "returnByValue": True,
            },
            session=sid,
        )
        extra = None
        if expression is not None:
            extra = dt.call(
                "Runtime.evaluate", {"expression": expression, "returnByValue": True}, session=sid
            )["result"]["value"]
    finally:
        dt.close()
    problems = []
    for ev in dt.events:
        method, p = ev.get("method"), ev.get("params", {})
        if method == "Runtime.exceptionThrown":
            d = p["exceptionDetails"]
            problems.append(f"exception: {d.get('exception', {}).get('description', d['text'])}")
        elif method == "Runtime.consoleAPICalled":  # the page has no scripts: any call is wrong
            problems.append(f"console.{p['type']}: {[a.get('value') for a in p['args']]}")
        elif method == "Log.entryAdded" and p["entry"]["level"] in ("error", "warning"):
            problems.append(f"log {p['entry']['level']}: {p['entry']['text']}")
    result = json.loads(facts["result"]["value"])
    if extra is not None:
        result["extra"] = json.loads(extra)
    return problems, result


@pytest.mark.slow  # a real Chromium
def test_chromium_loads_the_report_without_console_errors(tmp_path, run_dir):
    problems, facts = load_page(run_dir / "report.html", tmp_path / "profile")
    assert problems == []
    assert facts["svgs"] >= 5 and facts["rows"] == 3 and facts["height"] > 2000
    assert facts["title"].startswith("planar2_circle: ")


@pytest.mark.slow  # a real Chromium
def test_chromium_check_catches_a_broken_page(tmp_path, run_dir):
    broken = tmp_path / "broken.html"
    page = (run_dir / "report.html").read_text()
    inject = '<script>console.error("injected"); notAFunction();</script><img src="missing.png">'
    broken.write_text(page.replace("</body>", inject + "</body>"))
    problems, _ = load_page(broken, tmp_path / "profile")
    text = "\n".join(problems)
    assert "console.error: ['injected']" in text
    assert "notAFunction is not defined" in text
    assert "ERR_FILE_NOT_FOUND" in text


@pytest.mark.slow  # a real Chromium
def test_chromium_screenshot_is_not_blank(tmp_path, run_dir):
    import matplotlib.image

    png = tmp_path / "shot.png"
    proc = subprocess.run(
        [_chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}",
         f"--screenshot={png}", "--window-size=1280,2000", (run_dir / "report.html").as_uri()],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (2000, 1280)
    rgb = (img[..., :3] * 255).round().astype(np.uint8).reshape(-1, 3)
    packed = rgb[:, 0].astype(np.uint32) << 16 | rgb[:, 1].astype(np.uint32) << 8 | rgb[:, 2]
    colours, counts = np.unique(packed, return_counts=True)
    assert len(colours) > 50, f"only {len(colours)} colours"
    background = colours[counts.argmax()]
    assert all((background >> s) & 0xFF >= 240 for s in (16, 8, 0))  # the page is light ...
    ink = np.mean(packed != background)
    assert ink > 0.2, f"only {ink:.1%} of the pixels differ from the background"  # ... and full
    dark = np.mean(rgb.max(axis=1) < 100)
    assert dark > 0.002, f"only {dark:.2%} dark (text) pixels"
    # the plots are there: the palette's blue (tab:blue, #1f77b4) appears
    assert np.any(np.all(np.abs(rgb.astype(int) - [31, 119, 180]) < 12, axis=1))


# the legend, the axes and the drawing area of every plot, as chromium lays them out
LEGEND_JS = """JSON.stringify([...document.querySelectorAll('figure svg')].map(svg => {
  const box = b => b && {x: b.x, y: b.y, w: b.width, h: b.height};
  const legend = svg.querySelector('g[id^="legend_"]');
  const axes = svg.querySelector('g[id^="axes_"] > g[id^="patch_"]');
  return {key: svg.getAttribute('aria-label'), view: box(svg.viewBox.baseVal),
          legend: legend && box(legend.getBBox()), axes: axes && box(axes.getBBox()),
          entries: legend ? legend.querySelectorAll('g[id^="text_"]').length : 0};
}))"""
LONG_NAMES = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
    "tool_flange_joint",
]


@pytest.fixture(scope="module")
def seven_joint_run(tmp_path_factory) -> Path:
    """A short iiwa14 run whose joints carry a UR-style arm's long names (wider legends)."""
    import yaml

    from tests.conftest import SCENARIOS

    tmp = tmp_path_factory.mktemp("seven")
    rename = lambda text: re.sub(  # noqa: E731
        r"\bjoint([1-7])\b", lambda m: LONG_NAMES[int(m.group(1)) - 1], text
    )
    urdf = SCENARIOS.parent / "robots" / "iiwa14.urdf"
    (tmp / "iiwa14.urdf").write_text(rename(urdf.read_text()))
    data = yaml.safe_load(rename((SCENARIOS / "iiwa14_waypoints_arm_angle.yaml").read_text()))
    data["robot"]["urdf"] = str(tmp / "iiwa14.urdf")
    data["simulation"]["duration"] = 0.3
    data["criteria"] = [
        {"name": "tracking", "type": "error_ball", "after": 0.1, "radius": 0.05},
        {"name": "torque", "type": "signal_bound", "signal": "u", "max_abs": 500.0},
    ]
    run_scenario(write_scenario(tmp, data), out_dir=tmp / "run")
    return tmp / "run"


@pytest.mark.slow  # a real Chromium
def test_legends_are_whole_and_above_the_plot_in_chromium(tmp_path, seven_joint_run):
    """Every legend entry is drawn inside its figure and above the axes (none cut off, none
    over the data), for seven joints with long names: u has 7 + 1 entries (the bound)."""
    problems, facts = load_page(seven_joint_run / "report.html", tmp_path / "profile", LEGEND_JS)
    assert problems == []
    figures = {f["key"]: f for f in facts["extra"]}
    assert figures["u"]["entries"] == 8 and figures["E"]["entries"] == 7
    assert figures["error"]["entries"] == 3  # ‖e‖, the error ball, its window's start
    for key, f in figures.items():
        view, legend, axes = f["view"], f["legend"], f["axes"]
        assert legend is not None and axes is not None, key
        assert legend["x"] >= view["x"] - 0.5 and legend["y"] >= view["y"] - 0.5, (key, f)
        assert legend["x"] + legend["w"] <= view["x"] + view["w"] + 0.5, (key, f)
        assert legend["y"] + legend["h"] <= axes["y"] + 0.5, (key, f)  # above the axes


def test_legend_rows_read_across():
    from rlfj.outputs.report.plots import legend_columns

    # 8 pt text at about 0.6 em a character: short names fit many a row, long ones fewer
    assert legend_columns(["j1", "j2"], 7.0) == 2
    assert legend_columns([f"joint{k}" for k in range(7)], 7.0) == 7
    assert legend_columns(LONG_NAMES, 7.0) < 7
    assert legend_columns(["x" * 400], 7.0) == 1
