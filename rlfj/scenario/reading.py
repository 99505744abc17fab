"""The text of a scenario file: its size bounded, its encoding (UTF-8 or UTF-16) decoded.

A part of :mod:`rlfj.scenario.load` (the file itself and the bases it ``extends`` are read here).
"""

from __future__ import annotations

from pathlib import Path

from rlfj.errors import ErrorItem, ScenarioError

__all__ = ["MAX_FILE_BYTES", "read_text"]

MAX_FILE_BYTES = 2 * 1024 * 1024
"""Scenario files larger than this are rejected before parsing."""


def read_text(p: Path, file: str) -> str:
    """The text of the scenario file ``p`` (named ``file`` in errors): UTF-8 (a BOM allowed) or
    UTF-16 with its BOM, at most :data:`MAX_FILE_BYTES`."""

    def fail(message: str, line: int | None = None) -> ScenarioError:
        return ScenarioError([ErrorItem(file, line, None, "", message)])

    try:
        size = p.stat().st_size
        if p.is_dir():
            raise fail("is a directory, not a scenario file")
        if size > MAX_FILE_BYTES:
            raise fail(f"file is too large ({size} bytes; the limit is {_mib(MAX_FILE_BYTES)})")
        with p.open("rb") as f:  # FIFOs and devices report no size: read one byte past the cap
            raw = f.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise fail("file not found") from None
    except OSError as exc:
        raise fail(f"cannot read the file: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise fail(f"file is too large (more than {_mib(MAX_FILE_BYTES)})")
    try:
        if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
            return raw.decode("utf-16")
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise fail(
            f"not UTF-8 text (byte 0x{raw[exc.start]:02x} cannot be decoded)", line
        ) from None


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"
