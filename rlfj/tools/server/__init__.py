"""A background server that keeps rlfj's libraries loaded, so that ``rlfj run`` starts at once.

A fresh ``rlfj run`` spends about a second and a half before its loop on imports and one-time
set-up that is the same for every run: numpy, numba and its CPU target, dartpy, the scenario
schema, the writer's mcap and rerun. The first ``rlfj run`` starts a server (a detached
process) that does that once and then waits on a Unix socket; the next commands connect, hand
it their arguments, working directory, environment and their standard input, output and error
(the file descriptors themselves), and the server forks a child that runs the command exactly
as the command line would, on those descriptors. The client waits for the child's exit status
and exits with it; a signal it gets (Ctrl-C, SIGTERM, SIGHUP) is passed on to the child, and a
client that dies has its child stopped (SIGTERM: the run ends and finishes its files). Only
``run`` starts a server; ``run`` and ``validate`` use one that is up.

A server serves one installation as it was when it started: its socket's name is a hash of the
interpreter, of rlfj's files (paths, sizes, modification times), of the import path's folders
and of the environment variables read at import time (``NUMBA_*``, ``RLFJ_*``, ``PYTHON*``
...). Change any of them (edit rlfj, install a package, set ``NUMBA_CACHE_DIR``) and the next
command runs in its own process and starts a new server; the old one exits when idle. A server
exits after ``RLFJ_SERVER_IDLE_S`` seconds (default 900) with nothing to do; ``rlfj server
stop`` ends it at once. ``RLFJ_SERVER=0`` (or ``rlfj run --no-server``) never uses or starts
one. Sockets live in a folder only the user can enter (``RLFJ_SERVER_DIR``, else
``$XDG_RUNTIME_DIR/rlfj``, else ``/tmp/rlfj-server-<uid>``), and the server serves only
clients of its own user (checked by the socket's peer credentials).

The client (:mod:`~rlfj.tools.server.client`, the standard library only: the console script
imports it before anything else), the server (:mod:`~rlfj.tools.server.daemon`) and the
server's process (``python -m rlfj.tools.server``, which loads what every command would).
"""
