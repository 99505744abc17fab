from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

# every rlfj command the tests start runs in its own process: none uses or starts rlfj's
# background server (tests/test_server.py starts its own, in a folder of its own)
os.environ["RLFJ_SERVER"] = "0"

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"
ROBOTS = ROOT / "robots"


@pytest.fixture
def planar_yaml() -> dict:
    """The shipped planar scenario as a dict (edit it, then write it with ``write_scenario``)."""
    return yaml.safe_load((SCENARIOS / "planar2_circle.yaml").read_text())


def write_scenario(tmp_path: Path, data: dict, name: str = "scenario.yaml") -> Path:
    """Write a scenario into tmp_path with the robot path made absolute."""
    data = dict(data)
    robot = dict(data["robot"])
    if not Path(robot["urdf"]).is_absolute():
        robot["urdf"] = str((SCENARIOS / robot["urdf"]).resolve())
    data["robot"] = robot
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p
