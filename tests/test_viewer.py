"""A run's recording seen in rerun's own native viewer, headless, as a user would see it.

The viewer runs with no display (``rerun --headless --renderer vulkan``) on the software Vulkan
driver that Debian's ``chromium`` package ships (SwiftShader; ``tests/setup_system.sh`` installs
it) and is driven through ``rerun.experimental.ViewerClient``: the test opens the run's
``run.rrd``, waits until it has loaded, moves the time cursor to the end of the run and takes a
screenshot of the 3-D view. The arm's link origins and both paths are read from ``run.mcap``
(another writer than the recording's) and projected with the eye the viewer reports; the
picture must hold the arm (bright pixels at its link origins, none of them outside the image)
and the paths (their colours along their projected points).
"""

from __future__ import annotations

import io
import math
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rlfj.outputs.io import read_log
from rlfj.outputs.sinks.rerun_sink import PATHS, RRD_NAME, TIMELINE
from rlfj.runner import run_scenario

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FOV_Y_DEG = 55.0  # rerun's vertical field of view of a 3-D view's eye
BRIGHT = 90  # a pixel whose brightest channel reaches this is not background (13) or grid (<70)
START_TIMEOUT_S = 30.0
LOAD_TIMEOUT_S = 90.0
RENDER_TIMEOUT_S = 20.0
VIEWS = 8  # 3-D view, event log, scenario, five plots


def _swiftshader_icd() -> Path:
    """The SwiftShader Vulkan ICD of Debian's chromium (its chromium-common part)."""
    candidates: list[Path] = []
    for package in ("chromium", "chromium-common"):
        done = subprocess.run(["dpkg", "-L", package], capture_output=True, text=True)
        candidates += [
            Path(x) for x in done.stdout.split() if x.endswith("vk_swiftshader_icd.json")
        ]
    candidates.append(Path("/usr/lib/chromium/vk_swiftshader_icd.json"))
    for c in candidates:
        if c.is_file():
            return c
    pytest.fail(
        "no SwiftShader Vulkan driver (vk_swiftshader_icd.json of Debian's chromium):"
        " run `bash tests/setup_system.sh`"
    )


def _viewer_binary() -> Path:
    """rerun's native binary (not the Python shim, which outlives a SIGTERM to its group)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        pytest.fail(f"rerun's viewer binary is not installed ({exe}): pip install rerun-sdk")
    return exe


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Viewer:
    """A headless native rerun viewer in its own process group, and a client connected to it."""

    def __init__(self, workdir: Path) -> None:
        from rerun.experimental import ViewerClient

        icd = _swiftshader_icd()
        self.port = _free_port()
        self.log_path = workdir / "viewer.log"
        env = dict(os.environ)
        env["VK_ICD_FILENAMES"] = str(icd)
        env["LD_LIBRARY_PATH"] = f"{icd.parent}:{env.get('LD_LIBRARY_PATH', '')}".rstrip(":")
        env["HOME"] = str(workdir)  # no state of an earlier viewer, none left behind
        env["XDG_DATA_HOME"] = str(workdir / "data")
        env["XDG_CONFIG_HOME"] = str(workdir / "config")
        cmd = [str(_viewer_binary()), "--headless", "--renderer", "vulkan", "--port",
               str(self.port), "--window-size", "1600x900", "--hide-welcome-screen",
               "--memory-limit", "2GB"]  # fmt: skip
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(
                cmd, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        deadline = time.monotonic() + START_TIMEOUT_S
        last: Exception | None = None
        while True:
            if self.proc.poll() is not None:
                self.fail(f"the viewer exited with code {self.proc.returncode} at start")
            try:
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{self.port}/proxy")
                client.get_state()
                self.client = client
                return
            except Exception as exc:  # not listening yet
                last = exc
            if time.monotonic() > deadline:
                self.close()
                self.fail(f"no answer from the viewer within {START_TIMEOUT_S:.0f} s ({last})")
            time.sleep(0.2)

    def fail(self, message: str) -> None:
        tail = self.log_path.read_text(errors="replace")[-2000:] if self.log_path.exists() else ""
        pytest.fail(f"{message}\n--- viewer log (end) ---\n{tail}")

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)

    def open_at_end(self, rrd: Path, duration_s: float):
        """Open ``rrd``, wait for every view and the whole timeline, put the cursor at the end;
        returns the viewer's state."""
        self.client.open(str(rrd))
        end_ns = round(duration_s * 1e9)
        deadline = time.monotonic() + LOAD_TIMEOUT_S
        while True:
            state = self.client.get_state()
            recs = [r for r in state.recordings if r.store_id.startswith("Recording")]
            ends = [t.end for r in recs for t in r.timelines if t.name == TIMELINE]
            # the last sample is one control period before the duration
            loaded = bool(ends) and ends[0] is not None and ends[0] >= end_ns - 2e7
            if not state.loading and loaded and len(state.views) == VIEWS:
                break
            if time.monotonic() > deadline:
                self.fail(
                    f"{rrd} not loaded within {LOAD_TIMEOUT_S:.0f} s: loading={state.loading},"
                    f" {TIMELINE} ends at {ends}, {len(state.views)} of {VIEWS} views"
                )
            time.sleep(0.25)
        t_end = ends[0]
        self.client.set_time(TIMELINE, duration=np.timedelta64(t_end, "ns"), play_state="paused")
        while True:
            state = self.client.get_state()
            rec = next(r for r in state.recordings if r.store_id.startswith("Recording"))
            if rec.current_timeline == TIMELINE and rec.current_time == t_end:
                return state
            if time.monotonic() > deadline:
                self.fail(f"the time cursor did not reach {t_end} ns (at {rec.current_time})")
            time.sleep(0.1)


@pytest.fixture
def viewer(tmp_path: Path) -> Iterator[Viewer]:
    v = Viewer(tmp_path)
    try:
        yield v
    finally:
        v.close()
        assert v.proc.poll() is not None, "the viewer process is still running"


def _eye(client) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """position, look target and up of the 3-D view's eye, from the viewer's blueprint."""
    bp = client.get_blueprint().blueprint
    eyes = [v["EyeControls3D"] for v in bp.values() if "EyeControls3D" in v]
    assert len(eyes) == 1, f"the blueprint sets {len(eyes)} eyes for the 3-D view, not one"
    eye = eyes[0]
    return tuple(
        np.asarray(eye[k], dtype=np.float64) for k in ("position", "look_target", "eye_up")
    )


def _project(points: np.ndarray, eye, width: int, height: int) -> np.ndarray:
    """Pixel (column, row) of world points for a pinhole eye with rerun's vertical FOV."""
    position, target, up = eye
    f = target - position
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    q = points - position
    depth = q @ f
    assert np.all(depth > 0), "a point is behind the eye"
    k = (height / 2) / math.tan(math.radians(FOV_Y_DEG) / 2)
    return np.stack([width / 2 + k * (q @ r) / depth, height / 2 - k * (q @ u) / depth], axis=1)


def _near(mask: np.ndarray, px: np.ndarray, radius: int) -> np.ndarray:
    """For each pixel position, whether ``mask`` holds a true pixel within ``radius``."""
    h, w = mask.shape
    hits = []
    for x, y in np.round(px).astype(int):
        x0, x1, y0, y1 = (
            max(x - radius, 0),
            min(x + radius + 1, w),
            max(y - radius, 0),
            min(y + radius + 1, h),
        )
        hits.append(x0 < x1 and y0 < y1 and bool(mask[y0:y1, x0:x1].any()))
    return np.asarray(hits)


@pytest.mark.parametrize(
    ("scenario", "joints"),
    [("planar2_circle.yaml", 2), ("iiwa14_waypoints_arm_angle.yaml", 7)],
)
@pytest.mark.slow
def test_the_viewer_shows_the_arm_and_its_paths_at_the_end_of_the_run(
    tmp_path, viewer, scenario, joints
):
    out = tmp_path / "run"
    result = run_scenario(ROOT / "scenarios" / scenario, out, report=False)
    log = read_log(out / "run.mcap")
    assert len(log.layout.joints) == joints
    state = viewer.open_at_end(out / RRD_NAME, float(result.summary["timing"]["sim_time_s"]))

    reports = [(v.name, r.severity, r.summary) for v in state.views for r in v.reports]
    assert not reports, f"views report problems: {reports}"
    (view3d,) = [v for v in state.views if v.view_class == "3D"]
    eye = _eye(viewer.client)

    def check(image: np.ndarray) -> None:
        height, width, _ = image.shape
        assert width > 300 and height > 200, f"a {width}x{height} 3-D view"
        # the arm at its last recorded pose: every link origin inside the picture (the base too),
        # with the meshes drawn there
        links = _project(log.poses[-1, :, :3], eye, width, height)
        margin = 0.02 * min(width, height)
        inside = (
            (links[:, 0] > margin)
            & (links[:, 0] < width - margin)
            & (links[:, 1] > margin)
            & (links[:, 1] < height - margin)
        )
        assert inside.all(), f"link origins outside the {width}x{height} picture: {links[~inside]}"
        bright = image.max(axis=2) >= BRIGHT
        at_links = _near(bright, links, radius=6)
        assert at_links.mean() >= 0.75, f"no arm drawn at link origins {links[~at_links]}"
        lo, hi = np.floor(links.min(axis=0)).astype(int), np.ceil(links.max(axis=0)).astype(int)
        box = bright[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1]
        assert box.mean() > 0.05, f"the arm's box {lo}..{hi} is {box.mean():.1%} drawn"
        # ... and the arm is not a speck: its box spans a fair part of the picture
        assert max((hi - lo) / np.array([width, height])) > 0.2, f"the arm spans only {lo}..{hi}"

        # both paths, drawn up to the cursor in their own colours along their projected points
        frame = log.frame
        colour = np.zeros(image.shape[:2], dtype=bool)
        for _, _group, rgb in PATHS:
            colour |= np.abs(image - np.asarray(rgb)).sum(axis=2) < 90
        for _, group, rgb in PATHS:
            points = frame[[f"{group}.{a}" for a in "xyz"]].to_numpy()[:: max(len(frame) // 200, 1)]
            px = _project(points, eye, width, height)
            assert np.all((px >= 0) & (px < [width, height])), f"{group} leaves the picture"
            own = np.abs(image - np.asarray(rgb)).sum(axis=2) < 90
            lo, hi = (
                np.floor(px.min(axis=0)).astype(int) - 4,
                np.ceil(px.max(axis=0)).astype(int) + 4,
            )
            assert own[max(lo[1], 0) : hi[1] + 1, max(lo[0], 0) : hi[0] + 1].sum() >= 15, (
                f"{group}'s colour {rgb} is not in its box {lo}..{hi}"
            )
            hits = _near(colour, px, radius=4)  # the two paths overlap: either colour will do
            assert hits.mean() >= 0.5, f"only {hits.mean():.0%} of {group}'s points are drawn"

    # the viewer renders the frame at the cursor a moment after it moved (meshes and strips
    # are uploaded to the GPU as they come): screenshots are taken until one shows what is
    # asked, for up to RENDER_TIMEOUT_S; the last one's failure is the test's
    deadline = time.monotonic() + RENDER_TIMEOUT_S
    while True:
        png = viewer.client.take_screenshot(view3d.view_id)
        (tmp_path / "view3d.png").write_bytes(png)
        image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int64)
        try:
            check(image)
            return
        except AssertionError:
            if time.monotonic() > deadline:
                raise
        time.sleep(0.5)
