"""The server's process: ``python -m rlfj.tools.server serve SOCKET KEY`` (started by the
first ``rlfj run``, :func:`rlfj.tools.server.client.run_served`)."""

from __future__ import annotations

import sys
from pathlib import Path


def preload() -> None:
    """What every command's process would load before it does anything of its own: the
    command line, the runner and the build (numpy, numba, dartpy, the scenario schema), numba's
    CPU target and the writer's imports (:mod:`rlfj.tools.suite.warm`, which also freezes the
    heap, so that the children's collections never walk, and so copy, its pages, and turns
    the collector back on, off for these imports: every collection during them walks every
    object imported so far)."""
    import gc

    gc.disable()  # (as rlfj.tools.suite.nogc does for the suite's fork server)
    import rlfj.model.build  # noqa: F401
    import rlfj.runner  # noqa: F401
    import rlfj.scenario.load  # noqa: F401
    import rlfj.tools.suite.warm  # noqa: F401


def main(argv: list[str]) -> None:
    if len(argv) != 3 or argv[0] != "serve":
        sys.exit("usage: python -m rlfj.tools.server serve SOCKET KEY")
    from rlfj.cli import run_command_line
    from rlfj.tools.server.daemon import serve

    serve(Path(argv[1]), argv[2], run_command_line, preload)


if __name__ == "__main__":  # pragma: no cover - the server's process
    main(sys.argv[1:])
