"""The server's process (:mod:`rlfj.tools.server`): it binds the socket, waits for commands
and forks a child per command that takes over the client's streams, folder, environment and
signal dispositions and runs the command line (``run``, given by ``__main__``); it passes on
the signals the client forwards, stops a command whose client is gone, sends each client its
command's exit status, and exits when idle or told to stop."""

from __future__ import annotations

import os
import selectors
import signal
import socket
import stat
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rlfj.tools.server.client import (
    HEADER,
    SENDABLE,
    idle_s,
    receive,
    request,
    send,
)

# -- the server -----------------------------------------------------------------------------


class _Server:
    def __init__(self, path: Path, key: str, run: Callable[[list[str]], None]) -> None:
        self.path, self.key, self.run = path, key, run
        self.started = time.time()
        self.served = 0
        self.stopping = False
        self._inode = 0
        self.sel = selectors.DefaultSelector()
        self.children: dict[int, tuple[socket.socket | None, int]] = {}  # pid: (client, pidfd)

    def bind(self) -> socket.socket | None:
        """The listening socket, or None when another server already serves ``path``."""
        import fcntl

        lock = open(self.path.with_suffix(".lock"), "w")  # noqa: SIM115 - held while serving
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if self.path.exists():
                if request(self.path, "status") is not None:
                    return None
                self.path.unlink()
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.bind(str(self.path))
            os.chmod(self.path, stat.S_IRUSR | stat.S_IWUSR)
            sock.listen(64)
            return sock
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()

    def serve(self, listener: socket.socket) -> None:
        self.listener = listener
        listener.setblocking(False)
        self.sel.register(listener, selectors.EVENT_READ, ("accept", None))
        idle = idle_s()
        last = time.monotonic()
        while True:
            if self.children:
                timeout = None
            else:
                if self.stopping:
                    break
                timeout = idle - (time.monotonic() - last)
                if timeout <= 0:
                    break
            events = self.sel.select(timeout)
            for keyobj, _ in events:
                what, arg = keyobj.data
                if what == "accept":
                    self._accept()
                elif what == "client":
                    self._from_client(keyobj.fileobj, arg)  # type: ignore[arg-type]
                elif what == "child":
                    self._reap(arg)
            if events:  # idle from the last request, or from the end of the last command
                last = time.monotonic()
        self._close()

    def _close(self) -> None:
        try:
            if self.path.exists() and os.stat(self.path).st_ino == self._inode:
                self.path.unlink()
        except OSError:
            pass
        self.listener.close()

    def _accept(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except BlockingIOError:
            return
        fds: list[int] = []
        try:
            conn.setblocking(True)
            conn.settimeout(10.0)
            creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
            _pid, uid, _gid = struct.unpack("3i", creds)
            if uid != os.getuid():
                conn.close()
                return
            msg, fds = receive(conn, maxfds=3)
            op = msg.get("op")
            if op == "status":
                send(conn, self.status())
            elif op == "stop":
                self.stopping = True
                send(conn, {"op": "stopping", **self.status()})
            elif op == "run" and not self.stopping and msg.get("key") == self.key:
                if len(fds) != 3:
                    raise ValueError("a command without its standard streams")
                self._fork(conn, msg, fds)
                conn = None  # type: ignore[assignment]
            else:  # a stopping server (or another installation's client): it runs itself
                send(conn, {"op": "declined"})
        except (OSError, EOFError, ValueError):
            pass
        finally:
            for fd in fds:
                try:
                    os.close(fd)
                except OSError:
                    pass
            if conn is not None:
                conn.close()

    def status(self) -> dict[str, Any]:
        return {
            "op": "status",
            "pid": os.getpid(),
            "key": self.key,
            "started": self.started,
            "served": self.served,
            "running": len(self.children),
            "idle_s": idle_s(),
            "python": sys.executable,
        }

    def _fork(self, conn: socket.socket, msg: dict[str, Any], fds: list[int]) -> None:
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the command's process
            code = 3
            try:
                code = _child(self, conn, msg, fds)
            except BaseException:  # noqa: BLE001 - never back into the server's loop
                import traceback

                traceback.print_exc()
                sys.stderr.flush()
            os._exit(code)
        self.served += 1
        send(conn, {"op": "started", "pid": pid})
        conn.settimeout(None)
        conn.setblocking(False)
        pidfd = os.pidfd_open(pid)
        self.children[pid] = (conn, pidfd)
        self.sel.register(conn, selectors.EVENT_READ, ("client", pid))
        self.sel.register(pidfd, selectors.EVENT_READ, ("child", pid))

    def _from_client(self, conn: socket.socket, pid: int) -> None:
        """A forwarded signal, or the client gone (then its command is asked to stop)."""
        try:
            while True:
                head = conn.recv(HEADER.size, socket.MSG_PEEK)
                if not head:
                    raise EOFError
                if len(head) < HEADER.size:
                    return
                conn.setblocking(True)
                try:
                    msg, _ = receive(conn)
                finally:
                    conn.setblocking(False)
                if msg.get("op") == "signal" and int(msg.get("signum", 0)) in SENDABLE:
                    os.kill(pid, int(msg["signum"]))
        except BlockingIOError:
            return
        except (EOFError, OSError, ValueError):
            self.sel.unregister(conn)
            conn.close()
            _, pidfd = self.children[pid]
            self.children[pid] = (None, pidfd)
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass

    def _reap(self, pid: int) -> None:
        conn, pidfd = self.children.pop(pid)
        self.sel.unregister(pidfd)
        os.close(pidfd)
        _, status = os.waitpid(pid, 0)
        if conn is None:
            return
        self.sel.unregister(conn)
        try:
            conn.setblocking(True)
            if os.WIFSIGNALED(status):
                send(conn, {"op": "killed", "signum": os.WTERMSIG(status)})
            else:
                send(conn, {"op": "exit", "code": os.waitstatus_to_exitcode(status)})
        except OSError:
            pass
        conn.close()


def _child(server: _Server, conn: socket.socket, msg: dict[str, Any], fds: list[int]) -> int:
    """In the forked child: become the command's process (its streams, folder, environment,
    signals) and run the command line on its arguments."""
    import atexit
    import io
    import threading

    server.sel.close()
    server.listener.close()
    for other, pidfd in server.children.values():
        if other is not None:
            other.close()
        os.close(pidfd)
    conn.close()
    for target, fd in enumerate(fds):
        os.dup2(fd, target, inheritable=True)
        os.close(fd)
    os.chdir(msg["cwd"])
    os.umask(int(msg["umask"]))
    os.environ.clear()
    os.environ.update(msg["env"])
    import tempfile

    tempfile.tempdir = None  # found again from this environment, as a fresh process does
    ignored = set(msg.get("ignored", ()))
    for signum in (signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT, signal.SIGCHLD):
        signal.signal(signum, signal.SIG_IGN if signum in ignored else signal.SIG_DFL)
    signal.signal(
        signal.SIGINT,
        signal.SIG_IGN if signal.SIGINT in ignored else signal.default_int_handler,
    )
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)  # as in any Python process
    specs = msg["streams"]

    def text(fd: int, mode: str, spec: dict[str, Any]) -> io.TextIOWrapper:
        raw = io.FileIO(fd, mode, closefd=False)
        buffered = io.BufferedReader(raw) if mode == "r" else io.BufferedWriter(raw)
        return io.TextIOWrapper(
            buffered,  # type: ignore[arg-type]
            encoding=spec["encoding"],
            errors=spec["errors"],
            line_buffering=spec["line_buffering"] or (mode == "w" and os.isatty(fd)),
            write_through=fd == 2,
        )

    for name, fd, mode in (("stdin", 0, "r"), ("stdout", 1, "w"), ("stderr", 2, "w")):
        stream = text(fd, mode, specs[fd])
        setattr(sys, name, stream)
        setattr(sys, f"__{name}__", stream)
    sys.argv = ["rlfj", *msg["argv"]]
    sys.path[:] = msg.get("path", sys.path)
    if "numpy" in sys.modules:  # a fresh process's global generator is seeded afresh
        sys.modules["numpy"].random.seed()
    code = 0
    try:
        server.run(msg["argv"])
    except SystemExit as exc:
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code
        else:
            sys.stderr.write(f"{exc.code}\n")
            code = 1
    finally:
        # as the interpreter ends: its threads joined, then the exit functions
        getattr(threading, "_shutdown", lambda: None)()
        atexit._run_exitfuncs()
        for out in (sys.stdout, sys.stderr):
            try:
                out.flush()
            except (OSError, ValueError):
                pass
    return code


class _Stop(Exception):
    pass


def _stop(_signum: int, _frame: Any) -> None:
    raise _Stop


def serve(
    path: Path, key: str, run: Callable[[list[str]], None], preload: Callable[[], None]
) -> None:
    """The server's process: ``preload``, bind ``path``, then serve until idle, stopped or
    terminated (SIGTERM: at once; the commands running go on to their end), each command in a
    child that calls ``run`` with its arguments (a SystemExit's code is its exit code)."""
    os.chdir("/")
    server = _Server(path, key, run)
    try:
        preload()
        listener = server.bind()
    finally:
        path.with_suffix(".starting").unlink(missing_ok=True)
    if listener is None:
        return
    server._inode = os.stat(path).st_ino
    signal.signal(signal.SIGTERM, _stop)
    try:
        server.serve(listener)
    except _Stop:
        server._close()
