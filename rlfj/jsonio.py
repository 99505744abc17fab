"""The JSON files rlfj writes (summary.json, case.json, suite.json, compare.json, tune.json):
non-finite numbers become null, and a file is written whole or not at all."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any


def json_safe(v: Any) -> Any:
    """``v`` with every non-finite float replaced by None (JSON has no NaN or infinity)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_safe(x) for x in v]
    return v


def dumps(data: Any) -> str:
    """Indented JSON of :func:`json_safe` ``data``, with a final newline."""
    return json.dumps(json_safe(data), indent=2) + "\n"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` to ``path`` under a temporary name, then rename it: a reader sees the old
    file or the whole new one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(dumps(data))
    os.replace(tmp, path)
