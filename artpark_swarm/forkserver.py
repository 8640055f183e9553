"""A fork server: the run's processes imported once, each child forked from them.

Started as ``python -m <package> LAUNCH.json`` a child spends about half a second of CPU on
imports before it does anything (numpy, pydantic building the config's models, the protocol's
messages, zenoh, its own code): at 16 modules most of the run's start-up. ``up`` therefore starts
one fork server first (:meth:`ForkServer.start`), which imports that code once (:data:`PRELOAD`)
and then, for every child the supervisor asks for, forks and runs the child's package as
``python -m`` would (``runpy``), with the launch file as its only argument.

A forked child is set up like a :class:`subprocess.Popen` one: its own process group, stdin from
``/dev/null``, stdout and stderr appended to its log, a command line that reads
``python -m <package> LAUNCH.json`` (in ``ps`` and ``/proc/<pid>/cmdline``: :func:`retitle`) —
and it is a child of the launcher, not of the fork server: the server forks twice and the
middle process exits at once, so the child is re-parented to the launcher, which marked itself
a child subreaper (``prctl(PR_SET_CHILD_SUBREAPER)``) before it started the server. The
supervisor therefore waits for it, reaps it with its exit code and CPU, and signals its group
exactly as for a started one (:class:`Forked` is the part of ``Popen`` it uses).

Forking is safe only from a process with no other threads that matter and nothing open:
the server never opens a zenoh session or a Rerun recording (``rerun`` starts a tokio runtime
when imported: the recorder imports it after the fork, as it always did), and the
:data:`PRELOAD` imports start no thread but OpenBLAS's idle pool, which handles a fork itself.
The garbage collector is frozen before the first fork (:func:`gc.freeze`), so the children
share the imported objects' memory instead of each copying it on its first collection, and
their collections do not walk them. (Python's ``random`` draws a fresh seed in every forked
child by itself; the simulation's randomness is seeded from the config anyway.)

Where any of this is not available (no ``prctl``, the server does not come up, a fork fails)
the child is started with ``Popen`` as before: slower, never wrong.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import importlib
import json
import os
import runpy
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from artpark_protocol.runtime import process_cpu

SERVER = "artpark_swarm.forkserver"
"""The server's module (``python -m``)."""

PRELOAD = ("numpy", "pydantic", "zenoh", "artpark_protocol.launch", "modules.process",
           "coordinator.process", "recorder.process")
"""What the server imports before its first fork: every process's own code and what it loads
at start-up — not ``rerun`` (it starts threads when imported) nor ``scipy.optimize`` (loaded
by a coordinator that plans, after the fork)."""

READY_TIMEOUT = 30.0
"""Wall seconds the launcher waits for the server to have imported :data:`PRELOAD` (then it
starts children without it)."""
FORK_TIMEOUT = 10.0
"""Wall seconds the launcher waits for the server's answer to one fork."""
CLOSE_TIMEOUT = 5.0
"""Wall seconds a closed server gets to exit before it is killed."""

PR_SET_CHILD_SUBREAPER = 36
"""prctl(2) option: orphaned descendants of this process are re-parented to it."""

TITLE_ROOM = 512
"""Bytes of spare command line the server starts with, beyond the run folder's length, so that a
child can write its own (``python -m <package> RUN/launch/<name>.json``) over it."""


class Forked:
    """A child the fork server started, as the supervisor sees it: the part of
    :class:`subprocess.Popen` it uses (``pid``, ``returncode``, ``poll``, ``wait``,
    ``send_signal``). It is this process's child (re-parented here), so it is reaped here."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere: its status is gone (as Popen does)
                self.returncode = 0
            else:
                if pid != 0:
                    self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(0.01)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def set_subreaper(on: bool) -> bool:
    """Mark this process a child subreaper (or no longer); whether that worked (Linux only)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class ForkServer:
    """The launcher's end of one fork server (:meth:`start`, :meth:`spawn`, :meth:`close`)."""

    def __init__(self, popen: subprocess.Popen[bytes], sock: socket.socket) -> None:
        self.popen = popen
        self.sock = sock
        self.ready = False
        self.broken = False
        self._buffer = b""

    @classmethod
    def start(cls, run_dir: Path) -> ForkServer | None:
        """Start a server for the run in ``run_dir`` (its output to ``RUN/logs/forkserver.log``);
        None where this process cannot be a child subreaper. It imports while the launcher goes
        on; :meth:`spawn` waits for it the first time."""
        if not set_subreaper(True):
            return None
        ours, theirs = socket.socketpair()
        try:
            with open(run_dir / "logs" / "forkserver.log", "wb") as log:
                popen = subprocess.Popen(
                    [sys.executable, "-m", SERVER, str(theirs.fileno()), str(run_dir),
                     " " * (len(str(run_dir)) + TITLE_ROOM)],
                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    pass_fds=(theirs.fileno(),), process_group=0,
                    env=dict(os.environ, PYTHONUNBUFFERED="1"))
        except OSError:
            ours.close()
            set_subreaper(False)
            return None
        finally:
            theirs.close()
        return cls(popen, ours)

    def _line(self, deadline: float) -> dict[str, object] | None:
        """The server's next message (None: it closed, or nothing came before the deadline)."""
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(left)
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                return None
            if not data:
                return None
            self._buffer += data
        line, _, self._buffer = self._buffer.partition(b"\n")
        try:
            msg = json.loads(line)
        except ValueError:
            return None
        return msg if isinstance(msg, dict) else None

    def spawn(self, package: str, launch_path: Path, log_path: Path) -> Forked | None:
        """Fork a child that runs ``python -m package launch_path`` with its output appended to
        ``log_path``; None when the server cannot (the caller then starts it itself)."""
        if self.broken:
            return None
        if not self.ready:
            msg = self._line(time.monotonic() + READY_TIMEOUT)
            if msg is None or "ready" not in msg:
                self.broken = True
                return None
            self.ready = True
        request = {"package": package, "launch": str(launch_path), "log": str(log_path)}
        try:
            self.sock.sendall(json.dumps(request).encode() + b"\n")
        except OSError:
            self.broken = True
            return None
        msg = self._line(time.monotonic() + FORK_TIMEOUT)
        pid = None if msg is None else msg.get("pid")
        if not isinstance(pid, int):
            self.broken = msg is None  # (a fork that failed: the next may work)
            return None
        return Forked(pid)

    def cpu(self) -> float | None:
        """CPU seconds the server has used so far (``/proc``; None once it has ended)."""
        return process_cpu(self.popen.pid)

    def close(self) -> float | None:
        """Stop the server (it exits when its socket closes; killed after
        :data:`CLOSE_TIMEOUT`) and stop being a subreaper; the CPU seconds it used (None: not
        known). Its children run on."""
        used = self.cpu()  # (it does nothing more once asked nothing more)
        self.sock.close()
        try:
            self.popen.wait(CLOSE_TIMEOUT)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
        set_subreaper(False)
        return used


# ---------------------------------------------------------------------------------------------
# the server's side


def retitle(argv: list[str]) -> bool:
    """Make this process's command line (``/proc/self/cmdline``, what ``ps`` shows) read
    ``argv``, written over the one it was started with, padded with NULs; False where it does
    not fit or the kernel does not say where it is (``/proc/self/stat`` fields 48–49)."""
    try:
        stat = Path("/proc/self/stat").read_text()
        fields = stat[stat.rindex(")") + 2:].split()
        start, end = int(fields[45]), int(fields[46])
    except (OSError, ValueError, IndexError):
        return False
    text = b"\0".join(a.encode() for a in argv) + b"\0"
    if start == 0 or len(text) > end - start:
        return False
    ctypes.memmove(start, text.ljust(end - start, b"\0"), end - start)
    return True


def _become(request: dict[str, str], sock: socket.socket) -> None:
    """Set this freshly forked process up as the child ``request`` names and run it: returns
    (or raises ``SystemExit``) as ``python -m <package>`` would end."""
    os.setpgid(0, 0)
    sock.close()  # (the server's end: the launcher sees it close when the server ends)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)
    gc.enable()
    package, launch = request["package"], request["launch"]
    retitle([sys.executable, "-m", package, launch])
    sys.argv = [package, launch]
    runpy.run_module(package, run_name="__main__", alter_sys=True)


def serve(fd: int, run_dir: str) -> int:
    """The server: import :data:`PRELOAD`, say ready, then fork a child for each request on the
    socket ``fd`` until it closes. In a child this returns only as the child ends."""
    gc.disable()
    retitle([sys.executable, "-m", SERVER, str(fd), run_dir])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (the launcher stops it: it closes the socket)
    for name in PRELOAD:
        importlib.import_module(name)
    sock = socket.socket(fileno=fd)
    sock.sendall(json.dumps({"ready": os.getpid()}).encode() + b"\n")
    gc.freeze()
    buffer = b""
    while True:
        data = sock.recv(4096)
        if not data:
            return 0
        buffer += data
        while b"\n" in buffer:
            line, _, buffer = buffer.partition(b"\n")
            request = json.loads(line)
            sys.stdout.flush()
            sys.stderr.flush()
            r, w = os.pipe()
            try:
                middle = os.fork()
            except OSError as exc:
                os.close(r)
                os.close(w)
                sock.sendall(json.dumps({"error": str(exc)}).encode() + b"\n")
                continue
            if middle == 0:  # the middle process: fork the child, say its pid, exit
                os.close(r)
                try:
                    pid = os.fork()
                except OSError:
                    os._exit(1)
                if pid == 0:
                    os.close(w)
                    _become(request, sock)
                    return 0
                os.write(w, str(pid).encode())
                os._exit(0)
            os.close(w)
            said = os.read(r, 32)
            os.close(r)
            os.waitpid(middle, 0)  # gone: its child is the launcher's now
            reply = {"pid": int(said)} if said.isdigit() else {"error": "fork failed"}
            sock.sendall(json.dumps(reply).encode() + b"\n")


if __name__ == "__main__":
    raise SystemExit(serve(int(sys.argv[1]), sys.argv[2]))
