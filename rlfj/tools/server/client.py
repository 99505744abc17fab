"""The client side of rlfj's background server (:mod:`rlfj.tools.server`): which server
serves this installation (:func:`server_key`), where its socket is (:func:`socket_dir`), the
wire (length-prefixed JSON messages, the standard streams passed as file descriptors), and
:func:`run_served`, which the console script calls before anything else. Only the standard
library is imported here."""

from __future__ import annotations

import errno
import json
import os
import signal
import socket
import struct
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

try:  # hashlib's BLAKE2 without importing OpenSSL's bindings (a few ms of every command)
    from _blake2 import blake2b as _blake2b
except ImportError:  # pragma: no cover - another Python
    from hashlib import blake2b as _blake2b

SERVER_ENV = "RLFJ_SERVER"
DIR_ENV = "RLFJ_SERVER_DIR"
IDLE_ENV = "RLFJ_SERVER_IDLE_S"
#: seconds a server waits for a command before it exits
IDLE_S = 900.0
#: commands a server runs, and those that start one when none is up
SERVED = frozenset({"run", "validate"})
STARTS = frozenset({"run"})
#: what a client's request may weigh (arguments and environment)
MAX_REQUEST = 1 << 22
#: signals a client passes on to the command's process
FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
#: what a client may ask the server to send its command's process: those, and the stop and
#: continue of job control (Ctrl-Z, fg)
SENDABLE = (*FORWARDED, signal.SIGSTOP, signal.SIGCONT)
#: environment variables that differ between a server's processes and a fresh one's if they
#: change after its start (read at import time); all of them go into the server's key
_KEY_PREFIXES = ("NUMBA_", "RLFJ_", "PYTHON", "LD_", "OMP_", "OPENBLAS_", "MKL_", "DART")
#: and those whose folders a process finds at import (numba's user-wide cache, the temporary
#: folder of rlfj's fallback kernel cache)
_KEYED = frozenset({"HOME", "XDG_CACHE_HOME", "TMPDIR", "TEMP", "TMP"})
_NOT_KEYED = frozenset({SERVER_ENV, DIR_ENV, IDLE_ENV, "RLFJ_DEBUG"})
HEADER = struct.Struct("!I")


# -- where and which ------------------------------------------------------------------------


def enabled(env: dict[str, str] | os._Environ[str] | None = None) -> bool:
    """False when ``RLFJ_SERVER`` is ``0`` (or off/false/no), or where Unix sockets and fork are
    missing."""
    env = os.environ if env is None else env
    off = env.get(SERVER_ENV, "1").strip().lower() in ("0", "off", "false", "no")
    unix = hasattr(socket, "AF_UNIX") and hasattr(os, "fork") and sys.platform != "win32"
    return not off and unix


def socket_dir(env: dict[str, str] | os._Environ[str] | None = None) -> Path | None:
    """The user's private folder of sockets (made 0700 if missing); None when it exists but
    another user owns it or others may enter it (then no server is used)."""
    env = os.environ if env is None else env
    if env.get(DIR_ENV):
        path = Path(env[DIR_ENV])
    elif env.get("XDG_RUNTIME_DIR"):
        path = Path(env["XDG_RUNTIME_DIR"]) / "rlfj"
    else:
        path = Path("/tmp") / f"rlfj-server-{os.getuid()}"
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.stat()
    except OSError:
        return None
    if st.st_uid != os.getuid() or st.st_mode & 0o077:
        return None
    return path


def server_key() -> str:
    """What a server serves: the interpreter, rlfj's files, the import path's folders and the
    import-time environment, hashed (16 hex digits)."""
    h = _blake2b(digest_size=8)
    h.update(f"{sys.executable}\0{sys.version}\0".encode())
    root = Path(__file__).resolve().parent.parent
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
        for name in sorted(filenames):
            if name.endswith((".py", ".so", ".json", ".yaml")):
                try:
                    st = os.stat(os.path.join(dirpath, name))
                except OSError:
                    continue
                h.update(f"{dirpath}/{name}:{st.st_size}:{st.st_mtime_ns}\0".encode())
    for entry in sys.path:
        try:
            h.update(f"{entry}:{os.stat(entry or '.').st_mtime_ns}\0".encode())
        except OSError:
            h.update(f"{entry}:-\0".encode())
    for name in sorted(os.environ):
        if (name.startswith(_KEY_PREFIXES) or name in _KEYED) and name not in _NOT_KEYED:
            h.update(f"{name}={os.environ[name]}\0".encode())
    return h.hexdigest()


def command_of(args: Sequence[str]) -> str | None:
    """The subcommand ``args`` name (the first word that is not an option), or None."""
    for arg in args:
        if arg == "--":
            return None
        if not arg.startswith("-"):
            return arg
    return None


# -- the wire: length-prefixed JSON messages ------------------------------------------------


def send(sock: socket.socket, obj: Any, fds: Sequence[int] = ()) -> None:
    data = json.dumps(obj).encode()
    payload = HEADER.pack(len(data)) + data
    if fds:
        socket.send_fds(sock, [payload], list(fds))
    else:
        sock.sendall(payload)


def _recv_exact(sock: socket.socket, n: int, first: bytes = b"") -> bytes:
    buf = bytearray(first)
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise EOFError("the other end closed the socket")
        buf += chunk
    return bytes(buf)


def receive(sock: socket.socket, maxfds: int = 0) -> tuple[Any, list[int]]:
    """One message (and the file descriptors sent with its first bytes)."""
    fds: list[int] = []
    if maxfds:
        head, fds, _flags, _addr = socket.recv_fds(sock, HEADER.size, maxfds)
        if not head:
            raise EOFError("the other end closed the socket")
        head = _recv_exact(sock, HEADER.size, head)
    else:
        head = _recv_exact(sock, HEADER.size)
    (n,) = HEADER.unpack(head)
    if n > MAX_REQUEST:
        for fd in fds:
            os.close(fd)
        raise ValueError(f"a message of {n} bytes")
    return json.loads(_recv_exact(sock, n)), fds


# -- the client: the console script ---------------------------------------------------------


def connect(path: Path) -> socket.socket | None:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.connect(str(path))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.ECONNREFUSED:  # a server that died: its socket is stale
            try:
                path.unlink()
            except OSError:
                pass
        return None
    return sock


def _stream_spec(stream: Any) -> dict[str, Any]:
    return {
        "encoding": getattr(stream, "encoding", None) or "utf-8",
        "errors": getattr(stream, "errors", None) or "strict",
        "line_buffering": bool(getattr(stream, "line_buffering", False)),
    }


def run_served(args: Sequence[str]) -> int | None:
    """Run the command ``args`` in a server when one serves this installation (and start one
    when the command is ``run`` and none does); the command's exit code, or None when this
    process is to run it itself."""
    command = command_of(args)
    if command not in SERVED or not enabled() or "--no-server" in args:
        return None
    where = socket_dir()
    if where is None:
        return None
    key = server_key()
    path = where / f"{key}.sock"
    sock = connect(path) if path.exists() else None
    if sock is None:
        if command in STARTS:
            _start_server(path, key, quiet="-q" in args or "--quiet" in args)
        return None
    with sock:
        return _client(sock, list(args), key)


def _client(sock: socket.socket, args: list[str], key: str) -> int | None:
    request = {
        "op": "run",
        "key": key,
        "argv": args,
        "cwd": os.getcwd(),
        "path": list(sys.path),
        "env": dict(os.environ),
        "umask": _umask(),
        # what this process ignores (a background job's SIGINT) the command's process ignores
        "ignored": [int(n) for n in FORWARDED if signal.getsignal(n) == signal.SIG_IGN],
        "streams": [_stream_spec(sys.stdin), _stream_spec(sys.stdout), _stream_spec(sys.stderr)],
    }
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    previous: dict[int, Any] = {}
    caught: list[int] = []  # signals that came before the command started

    def forward(signum: int, _frame: Any) -> None:
        caught.append(signum)
        try:
            send(sock, {"op": "signal", "signum": signum})
        except OSError:
            pass

    def suspend(_signum: int, _frame: Any) -> None:
        """Ctrl-Z: the command's process stops too, and goes on with this one (fg, bg)."""
        forward(signal.SIGSTOP, None)
        signal.signal(signal.SIGTSTP, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTSTP)  # returns once this process is continued
        signal.signal(signal.SIGTSTP, suspend)
        forward(signal.SIGCONT, None)

    # from before the request on: a Ctrl-C that comes while the command starts reaches it
    for sig in FORWARDED:
        if signal.getsignal(sig) != signal.SIG_IGN:
            previous[int(sig)] = signal.signal(sig, forward)
    if signal.getsignal(signal.SIGTSTP) != signal.SIG_IGN:
        previous[signal.SIGTSTP] = signal.signal(signal.SIGTSTP, suspend)
    try:
        send(sock, request, fds=[0, 1, 2])
        reply, _ = receive(sock)
    except (OSError, EOFError, ValueError):
        reply = {}
    if reply.get("op") != "started":  # nothing ran (a stale or stopping server): we run it
        for number, handler in previous.items():
            signal.signal(number, handler)
        for number in caught:
            if number in FORWARDED:
                os.kill(os.getpid(), number)
        return None
    try:
        while True:
            try:
                reply, _ = receive(sock)
            except (EOFError, OSError, ValueError):
                sys.stderr.write("rlfj: the server ended before the command did\n")
                return 3
            if reply.get("op") == "exit":
                return int(reply["code"])
            if reply.get("op") == "killed":  # by a signal: end the same way
                for number, handler in previous.items():
                    signal.signal(number, handler)
                previous.clear()
                died = int(reply["signum"])
                signal.signal(died, signal.SIG_DFL)
                os.kill(os.getpid(), died)
                return 128 + died
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: how long a server may take to load and bind before its start marker counts as stale
START_S = 120.0


def _start_server(path: Path, key: str, *, quiet: bool) -> None:
    """Start a detached server for the next commands (this one runs in its own process),
    unless another command is starting one (its marker file, removed once it listens)."""
    marker = path.with_suffix(".starting")
    try:
        if time.time() - marker.stat().st_mtime > START_S:
            marker.unlink()
    except OSError:
        pass
    try:
        os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    except OSError:
        return  # another command starts it
    import subprocess

    try:
        proc = subprocess.Popen(
            # -P: the server's import path is the interpreter's, without the folder it starts in
            [sys.executable, "-P", "-m", "rlfj.tools.server", "serve", str(path), key],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
            close_fds=True,
        )
    except OSError:
        marker.unlink(missing_ok=True)
        return
    if not quiet:
        sys.stderr.write(
            f"rlfj: started a background server (pid {proc.pid}) so that the next commands "
            f"start at once; it exits after {idle_s():g} s idle ('rlfj server stop', "
            f"{SERVER_ENV}=0 to go without)\n"
        )


def idle_s() -> float:
    try:
        return max(1.0, float(os.environ.get(IDLE_ENV, IDLE_S)))
    except ValueError:
        return IDLE_S


def request(path: Path, op: str) -> dict[str, Any] | None:
    """A server's answer to ``op`` ("status", "stop"); None when none answers at ``path``."""
    sock = connect(path)
    if sock is None:
        return None
    with sock:
        try:
            sock.settimeout(10.0)
            send(sock, {"op": op})
            return receive(sock)[0]
        except (OSError, EOFError, ValueError):
            return None


def servers() -> list[Path]:
    """The sockets of this user's servers (some may be stale)."""
    where = socket_dir()
    return sorted(where.glob("*.sock")) if where is not None else []


def start(*, wait_s: float = 120.0) -> tuple[Path, dict[str, Any] | None]:
    """Start a server for this installation unless one is up, and wait until it answers."""
    where = socket_dir()
    if where is None:
        raise OSError("no private folder for the server's socket")
    key = server_key()
    path = where / f"{key}.sock"
    status = request(path, "status") if path.exists() else None
    if status is None:
        _start_server(path, key, quiet=True)
        deadline = time.monotonic() + wait_s
        while status is None and time.monotonic() < deadline:
            time.sleep(0.05)
            status = request(path, "status") if path.exists() else None
    return path, status
