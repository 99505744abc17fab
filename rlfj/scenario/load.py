"""Load a scenario file: YAML -> validated :class:`ScenarioSpec` with file positions in errors.

(Minimal version; the position-aware loader replaces the body of :func:`load_scenario`.)
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import yaml
from pydantic import ValidationError

from rlfj.errors import ErrorItem, ScenarioError
from rlfj.scenario.schema import ScenarioSpec


@dataclass(frozen=True)
class Scenario:
    """A validated scenario and where it came from."""

    spec: ScenarioSpec
    path: Path  # the scenario file (absolute)
    text: str  # the YAML text as read
    sha256: str  # of the fully resolved scenario (canonical JSON of the spec)

    @property
    def base_dir(self) -> Path:
        return self.path.parent

    def resolve_path(self, p: str) -> Path:
        """Paths in a scenario are relative to the scenario file."""
        q = Path(p)
        return q if q.is_absolute() else (self.base_dir / q).resolve()

    def resolved_yaml(self) -> str:
        """The fully resolved scenario as YAML text (defaults filled in)."""
        data = self.spec.model_dump(mode="json", by_alias=True)
        return yaml.safe_dump(data, sort_keys=False)


def spec_sha256(spec: ScenarioSpec) -> str:
    return hashlib.sha256(spec.model_dump_json(by_alias=True).encode()).hexdigest()


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError([ErrorItem(str(p), None, None, "", f"cannot read: {exc.strerror}")])
    data = yaml.safe_load(text)
    try:
        spec = ScenarioSpec.model_validate(data)
    except ValidationError as exc:
        items = [
            ErrorItem(str(p), None, None, ".".join(str(x) for x in e["loc"]), e["msg"])
            for e in exc.errors()
        ]
        raise ScenarioError(items) from None
    return Scenario(spec=spec, path=p.resolve(), text=text, sha256=spec_sha256(spec))
