"""A run's recording seen in rerun's own native viewer, headless, as a user would see it.

The viewer runs with no display (``rerun --headless --renderer vulkan``) on the software Vulkan
driver that Debian's ``chromium`` package ships (SwiftShader; ``tests/setup_system.sh`` installs
it) and is driven through ``rerun.experimental.ViewerClient``: the test opens the run's
``run.rrd``, waits until it has loaded, moves the time cursor to several times of the run and
takes a screenshot of the 3-D view once the picture has settled (the frame drawn just after the
cursor moves may not have the joint transforms yet). The arm's poses and both paths are read
from ``run.mcap`` (another writer than the recording's) and projected with the eye the viewer
reports: every link must be drawn along the line from its parent's origin to its own, and the
task frame at the actual path's point, within a few pixels; the pose of another time must not
fit the same picture.
"""

from __future__ import annotations

import io
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rlfj.outputs.io import read_log
from rlfj.outputs.sinks.rerun_sink import AXES, PATHS, RRD_NAME, TIMELINE
from rlfj.runner import run_scenario

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FOV_Y_DEG = 55.0  # rerun's vertical field of view of a 3-D view's eye
BRIGHT = 90  # a pixel whose brightest channel reaches this is not background (13) or grid (<70)
START_TIMEOUT_S = 30.0
LOAD_TIMEOUT_S = 90.0
RENDER_TIMEOUT_S = 60.0
STABLE_SHOTS = 3  # identical screenshots in a row: the picture has settled
SHOT_INTERVAL_S = 0.5
ARM_RADIUS_PX = 4  # "within a few pixels": the drawn arm near the log's skeleton and tip
CURSORS = (0.3, 0.65, 1.0)  # the times the pose is checked at, as fractions of the run
OTHER_POSE_PX = 40.0  # a pose farther than this from the drawn one (some link origin) ...
OTHER_POSE_RATIO = 1.25  # ... leaves this much more of the robot's pixels off its links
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
        return self.move_cursor(ends[0])

    def move_cursor(self, t_ns: int):
        """Put the (paused) time cursor at ``t_ns``; returns the viewer's state once it is there."""
        self.client.set_time(TIMELINE, duration=np.timedelta64(t_ns, "ns"), play_state="paused")
        deadline = time.monotonic() + LOAD_TIMEOUT_S
        while True:
            state = self.client.get_state()
            rec = next(r for r in state.recordings if r.store_id.startswith("Recording"))
            if rec.current_timeline == TIMELINE and rec.current_time == t_ns:
                return state
            if time.monotonic() > deadline:
                self.fail(f"the time cursor did not reach {t_ns} ns (at {rec.current_time})")
            time.sleep(0.1)

    def stable_screenshot(self, view_id, path: Path) -> np.ndarray:
        """A screenshot of the view once the picture has settled: the viewer draws the frame at
        a new cursor a moment later (the joint transforms and meshes reach the GPU as they
        come; a frame taken at once can show the arm at its zero pose), so screenshots are
        taken until STABLE_SHOTS in a row, SHOT_INTERVAL_S apart, are the same picture."""
        deadline = time.monotonic() + RENDER_TIMEOUT_S
        shots: list[bytes] = []
        while True:
            time.sleep(SHOT_INTERVAL_S)
            try:
                png = self.client.take_screenshot(view_id)
            except TimeoutError:  # the viewer is busy drawing (software Vulkan, a loaded CPU)
                if time.monotonic() > deadline:
                    self.fail(f"no screenshot within {RENDER_TIMEOUT_S:.0f} s")
                continue
            img = Image.open(io.BytesIO(png)).convert("RGB")
            shots.append(img.tobytes())
            if len(shots) >= STABLE_SHOTS and len(set(shots[-STABLE_SHOTS:])) == 1:
                img.save(path)
                return np.asarray(img).astype(np.int64)
            if time.monotonic() > deadline:
                img.save(path)
                self.fail(f"the 3-D view did not settle within {RENDER_TIMEOUT_S:.0f} s")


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


def _tree(log) -> list[tuple[int, int]]:
    """(parent, child) indexes into the log's links of every URDF joint between two of them,
    from the URDF the log carries."""
    from rlfj.model.urdf import read_urdf

    ((name, text),) = log.attachments.items()
    urdf = read_urdf(Path(name), text.decode())
    index = {link: i for i, link in enumerate(log.layout.links)}
    return [
        (index[j.parent], index[j.child])
        for j in urdf.joints
        if j.parent in index and j.child in index
    ]


def _arm_pixels(image: np.ndarray) -> np.ndarray:
    """Pixels drawn in the 3-D view: bright (not background or grid)."""
    return image.max(axis=2) >= BRIGHT


def _distance_to_skeleton(pix: np.ndarray, origins: np.ndarray, tree) -> np.ndarray:
    """Each pixel's distance to the nearest link line (parent origin -> child origin) [px]."""
    best = np.full(len(pix), np.inf)
    for parent, child in tree:
        a, b = origins[parent], origins[child]
        d = b - a
        length2 = float(d @ d)
        u = np.clip(((pix - a) @ d) / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(pix))
        best = np.minimum(best, np.linalg.norm(pix - (a + u[:, None] * d), axis=1))
    return best


def _axes_length(rrd: Path) -> float:
    """The world axes' length [m] the recording draws (``world/axes``)."""
    import rerun as rr

    for chunk in rr.chunk.RrdReader(rrd).stream():
        if chunk.entity_path == f"/{AXES}":
            d = chunk.to_record_batch().to_pydict()
            (length,) = [v for k, v in d.items() if k.endswith("axis_length")]
            return float(np.ravel(length[0])[0])
    pytest.fail(f"{rrd} draws no world axes")


def _polyline_pixels(shape, px: np.ndarray, margin: float) -> np.ndarray:
    """Pixels within ``margin`` of the polyline through the pixel positions ``px``."""
    from scipy.ndimage import binary_dilation

    height, width = shape[:2]
    mask = np.zeros((height, width), dtype=bool)
    for a, b in zip(px[:-1], px[1:], strict=True):
        n = int(np.ceil(np.abs(b - a).max())) + 1
        pts = np.round(a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]).astype(int)
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < width) & (pts[:, 1] >= 0) & (pts[:, 1] < height)
        mask[pts[ok, 1], pts[ok, 0]] = True
    r = int(np.ceil(margin))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return binary_dilation(mask, structure=xx**2 + yy**2 <= margin**2)


def not_the_robot(shape, eye, poses, m, root: int, axes_length: float, frame) -> np.ndarray:
    """What else the 3-D view draws, to leave out of the robot's pixels: the world axes (at the
    root link's frame) and both paths, within a few pixels of their lines."""
    from tests.test_mcap_sink import rotate

    height, width = shape[:2]
    origin = poses[m, root, :3]
    mask = np.zeros((height, width), dtype=bool)
    for e in np.eye(3):
        end = origin + rotate(poses[m, root, 3:], e)[0] * axes_length
        mask |= _polyline_pixels(shape, _project(np.array([origin, end]), eye, width, height), 8)
    for _, group, _ in PATHS:
        points = frame[[f"{group}.{a}" for a in "xyz"]].to_numpy()[:: max(len(frame) // 2000, 1)]
        mask |= _polyline_pixels(shape, _project(points, eye, width, height), 5)
    return mask


def check_pose(image, eye, poses, m, tree, tip, exclude=None) -> None:
    """The robot is drawn in pose ``m`` of the log (``poses``: its world poses of the links,
    (M, L, 7)), and in no pose of another time:

    - along every link, from its parent's origin to its own, robot pixels within ARM_RADIUS_PX
      of the projected line, and the task frame ``tip`` (the actual path's point at that time,
      world xyz) drawn too;
    - the picture is explained by pose ``m`` better than by any logged pose that is more than
      OTHER_POSE_PX away from it: the distance within which 99 % of the robot's pixels lie of
      its link lines is at least OTHER_POSE_RATIO times larger for the other pose.
    """
    height, width, _ = image.shape
    arm = _arm_pixels(image)
    origins = _project(poses[m, :, :3], eye, width, height)
    bad = []
    for parent, child in tree:
        a, b = origins[parent], origins[child]
        n = max(2, int(np.linalg.norm(b - a) // 3))  # a point every ~3 px along the link
        line = a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]
        drawn = _near(arm, line, radius=ARM_RADIUS_PX)
        if drawn.mean() < 0.9:
            bad.append(f"link {child}: {drawn.mean():.0%} of {a.round()}..{b.round()} drawn")
    assert not bad, "the robot is not drawn in this pose: " + "; ".join(bad)
    # the task frame on the actual path: the log's path point is a link origin of the drawn arm
    tip_px = _project(np.asarray(tip)[None, :], eye, width, height)
    gap = np.linalg.norm(origins - tip_px, axis=1).min()
    assert gap < 1.0, f"no task frame drawn at the actual path's point {tip_px} ({gap:.1f} px)"
    ys, xs = np.nonzero(arm if exclude is None else arm & ~exclude)  # the robot, not the axes
    pix = np.stack([xs, ys], axis=1)[::4].astype(np.float64)
    spread = np.percentile(_distance_to_skeleton(pix, origins, tree), 99)
    for k in range(0, len(poses), max(1, len(poses) // 100)):
        other = _project(poses[k, :, :3], eye, width, height)
        if np.abs(other - origins).max() <= OTHER_POSE_PX:
            continue
        spread_k = np.percentile(_distance_to_skeleton(pix, other, tree), 99)
        assert spread_k >= OTHER_POSE_RATIO * spread, (
            f"the robot's pixels lie within {spread_k:.0f} px of the links of sample {k}'s pose, "
            f"not clearly farther than from pose {m}'s ({spread:.0f} px): pose {m} is not drawn "
            "(not drawn in this pose)"
        )


def check_paths(image: np.ndarray, eye, frame) -> None:
    """Both paths (whole, the cursor at the end), drawn in their own colours along their
    projected points."""
    height, width, _ = image.shape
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


@pytest.mark.parametrize(
    ("scenario", "joints"),
    [("planar2_circle.yaml", 2), ("iiwa14_waypoints_arm_angle.yaml", 7)],
)
@pytest.mark.slow
def test_the_viewer_draws_the_arm_in_the_logged_pose(tmp_path, viewer, scenario, joints):
    """At several times the drawn robot is in the pose run.mcap records (every link, and the
    task frame on the actual path), and a pose of another time does not fit the picture."""
    out = tmp_path / "run"
    result = run_scenario(ROOT / "scenarios" / scenario, out, report=False)
    log = read_log(out / "run.mcap")
    assert len(log.layout.joints) == joints
    tree = _tree(log)
    assert len(tree) >= joints
    state = viewer.open_at_end(out / RRD_NAME, float(result.summary["timing"]["sim_time_s"]))
    reports = [(v.name, r.severity, r.summary) for v in state.views for r in v.reports]
    assert not reports, f"views report problems: {reports}"
    (view3d,) = [v for v in state.views if v.view_class == "3D"]
    eye = _eye(viewer.client)
    frame = log.frame
    t_samples = frame.index.to_numpy()
    axes_length = _axes_length(out / RRD_NAME)
    root = next(i for i in range(len(log.layout.links)) if i not in {c for _, c in tree})
    p = frame[["p.x", "p.y", "p.z"]].to_numpy()

    for k, fraction in enumerate(CURSORS):
        m = round(fraction * (len(log.pose_t) - 1))
        t_ns = round(log.pose_t[m] * 1e9)
        viewer.move_cursor(t_ns)
        image = viewer.stable_screenshot(view3d.view_id, tmp_path / f"view3d_{k}.png")
        height, width, _ = image.shape
        assert width > 300 and height > 200, f"a {width}x{height} 3-D view"
        links = _project(log.poses[m, :, :3], eye, width, height)
        assert ((links > 0) & (links < [width, height])).all(), f"links outside: {links}"
        tip = p[np.searchsorted(t_samples, log.pose_t[m] - 1e-12)]
        axes = not_the_robot(image.shape, eye, log.poses, m, root, axes_length, frame)
        check_pose(image, eye, log.poses, m, tree, tip, axes)
        # the same check fails for the pose of the time farthest from this one in the picture
        moved = [
            np.abs(_project(pose[:, :3], eye, width, height) - links).max() for pose in log.poses
        ]
        other = int(np.argmax(moved))
        assert moved[other] > OTHER_POSE_PX, f"the arm hardly moves ({moved[other]:.0f} px)"
        tip_other = p[np.searchsorted(t_samples, log.pose_t[other] - 1e-12)]
        with pytest.raises(AssertionError, match="not drawn in this pose|no task frame"):
            check_pose(image, eye, log.poses, other, tree, tip_other, axes)
    check_paths(image, eye, frame)


@pytest.mark.slow
def test_a_live_run_grows_in_the_viewer_while_it_goes(tmp_path, viewer):
    """``rlfj run --connect`` streams the recording to an open viewer as the run goes: the
    viewer's timeline grows several times before the run has ended, and run.rrd is written."""
    out = tmp_path / "run"
    url = f"rerun+http://127.0.0.1:{viewer.port}/proxy"
    # at most 3x real time: the run lasts 2 s or more on any machine, however fast
    cmd = [str(Path(sys.executable).parent / "rlfj"), "run", str(ROOT / "scenarios" /
           "planar2_circle.yaml"), "--out", str(out), "--no-report", "--connect", url,
           "--set", "simulation.duration=6", "--realtime", "3"]  # fmt: skip
    log_path = tmp_path / "run.log"
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    seen: list[int] = []  # the timeline's end each time it grew while the run was going
    try:
        while proc.poll() is None:
            state = viewer.client.get_state()
            ends = [
                t.end
                for r in state.recordings
                if r.store_id.startswith("Recording")
                for t in r.timelines
                if t.name == TIMELINE and t.end is not None
            ]
            running = proc.poll() is None  # asked after the state: the run was still going
            if ends and running and (not seen or ends[0] > seen[-1]):
                seen.append(int(ends[0]))
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=60)
    output = log_path.read_text(errors="replace")
    assert proc.returncode in (0, 1), output  # passed or failed its criteria, not a crash
    assert len(seen) >= 2, f"the viewer's recording grew {len(seen)} times during the run: {seen}"
    assert seen == sorted(seen) and seen[0] < 6e9 - 1e9
    assert (out / RRD_NAME).is_file() and (out / "run.mcap").is_file()
    # the whole run reached the viewer too
    deadline = time.monotonic() + LOAD_TIMEOUT_S
    while True:
        state = viewer.client.get_state()
        ends = [
            t.end
            for r in state.recordings
            if r.store_id.startswith("Recording")
            for t in r.timelines
            if t.name == TIMELINE and t.end is not None
        ]
        if ends and ends[0] >= 6e9 - 2e7:
            break
        assert time.monotonic() < deadline, f"the viewer has the run up to {ends}, not 6 s"
        time.sleep(0.25)
