"""The JSON files rlfj writes (summary.json, case.json, suite.json, compare.json, tune.json,
the baseline): non-finite numbers become null, and a file is written whole or not at all (as
are the other files written in one piece: the reports, suite.md, the JUnit XML)."""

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


def write_text_atomic(path: Path, content: str | bytes) -> None:
    """Write ``content`` (text as UTF-8) to ``path`` under a temporary name (``summary.json.tmp``
    for ``summary.json``), then rename it: a reader sees the old file or the whole new one, and
    a failed write leaves neither a temporary file nor half a file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        if isinstance(content, bytes):
            tmp.write_bytes(content)
        else:
            tmp.write_text(content, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write :func:`dumps` ``data`` to ``path`` with :func:`write_text_atomic`."""
    write_text_atomic(path, dumps(data))
