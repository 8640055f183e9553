"""Start, watch and stop the processes of one run.

Each child runs as ``python -m <package> RUN/launch/<name>.json``
(:mod:`artpark_protocol.launch`) in its own process group, its stdout and stderr to
``RUN/logs/<name>.log``: forked by the run's fork server where there is one
(:mod:`artpark_swarm.forkserver`: its code already imported, never a fork of a process that has
opened zenoh or rerun), else started with :class:`subprocess.Popen`. Either way it is this
process's child, watched, signalled and reaped alike.
:func:`start_swarm` starts the coordinator (the zenoh hub, so first), the recorder and one
process per module; :func:`stop_children` sends SIGTERM to every live child and SIGKILL to
whoever is still there at the deadline — no process is left behind. :func:`claim_hub_ports`
makes a run the only one on its hub ports for as long as it goes.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from artpark_protocol.config import SwarmConfig, endpoint_port
from artpark_protocol.errors import UserError
from artpark_protocol.ids import LAUNCHER, RECORDER
from artpark_protocol.launch import (
    CoordinatorLaunch,
    Launch,
    ModuleLaunch,
    RecorderLaunch,
    write_launch,
)
from artpark_protocol.runtime import EXIT_BUSY, process_cpu
from artpark_protocol.security import new_credentials, write_credentials, write_dictionary
from artpark_swarm.forkserver import Forked, ForkServer

TERM_TIMEOUT = 8.0
"""Wall seconds between SIGTERM and SIGKILL."""

PACKAGE_OF_ROLE = {"coordinator": "coordinator", "recorder": "recorder", "module": "modules"}
"""The package each role runs as ``python -m <package>``."""


@dataclass
class Child:
    """One started process of the run (one instance: a restart is a new Child)."""

    role: str  # coordinator | recorder | module
    module: str | None
    name: str
    popen: subprocess.Popen[bytes] | Forked
    log: IO[bytes]
    log_path: Path
    spec: Launch | None = None
    started: float = 0.0
    """unix time it was started"""
    ended: float | None = None
    """unix time it was seen gone"""
    cpu: float | None = None
    """CPU seconds (user + system, all its threads) it used, once it ended (None: not reaped
    here, or still running)"""
    cpu_start: float | None = None
    """CPU seconds it had used when the run got under way (its start-up; None: not taken)"""
    killed: bool = False
    """SIGKILLed as hung (:meth:`Supervisor.kill`)"""
    ran: tuple[int, float] | None = None
    """(its main thread's run time [ns], the monotonic time it was last seen to change)"""

    def record(self) -> dict[str, object]:
        """Its entry in ``run.json``'s ``processes``."""
        return {"role": self.role, "module": self.module, "name": self.name, "pid": self.pid,
                "forked": isinstance(self.popen, Forked), "start": self.started,
                "end": self.ended,
                "exit": None if self.ended is None else self.popen.returncode,
                "cpu": self.cpu, "log": str(self.log_path)}

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        """Whether it still runs; one that ended is reaped here, with its resource usage (its
        exit code goes to ``popen.returncode``, as :meth:`subprocess.Popen.poll` sets it)."""
        if self.popen.returncode is not None:
            return False
        try:
            pid, status, usage = os.wait4(self.popen.pid, os.WNOHANG)
        except ChildProcessError:  # reaped elsewhere already
            return self.popen.poll() is None
        if pid == 0:
            return True
        self.popen.returncode = os.waitstatus_to_exitcode(status)
        self.cpu = usage.ru_utime + usage.ru_stime
        return False

    def cpu_now(self) -> float | None:
        """CPU seconds it has used so far (``/proc``; None once it has ended)."""
        return process_cpu(self.popen.pid)

    def still_for(self) -> float:
        """Wall seconds its main thread — the one that runs its loop — has not run (the
        scheduler's account, ``/proc/<pid>/task/<pid>/schedstat``, in ns: a thread that wakes
        for a moment counts; one stopped, or blocked in a deadlock, does not), counted from the
        first call; 0 once it has ended."""
        try:
            ran = int(Path(f"/proc/{self.pid}/task/{self.pid}/schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):
            return 0.0
        now = time.monotonic()
        if self.ran is None or self.ran[0] != ran:
            self.ran = (ran, now)
        return now - self.ran[1]

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` wall seconds for it to end (reaped by :meth:`alive`); whether it
        has."""
        deadline = time.monotonic() + timeout
        while self.alive():
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.killpg(self.popen.pid, sig)
            except ProcessLookupError:
                pass


def check_hub_ports(config: SwarmConfig, config_path: Path) -> None:
    """UserError when a local hub endpoint is already taken — another swarm is probably
    running there, and our modules would join it instead."""
    for ep in config.zenoh.listen:
        proto, _, addr = ep.partition("/")
        host, _, port = addr.rpartition(":")
        if proto != "tcp" or not port.isdigit() or int(port) == 0:
            continue
        host = host.strip("[]")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind((host, int(port)))
            except OSError as exc:
                raise UserError(f"{config_path}: zenoh.listen: {ep} is not available "
                                f"({exc.strerror}; another swarm running?)") from None


@dataclass(frozen=True)
class Secrets:
    """The credentials of one run: a file per member and the hub's dictionary of all."""

    folder: Path
    dictionary: Path
    members: dict[str, Path]

    def of(self, member: str) -> Path:
        return self.members[member]


def make_secrets(config: SwarmConfig, run_dir: Path) -> Secrets:
    """Fresh credentials for the recorder, the launcher and every module (external ones too),
    in ``RUN/secrets`` (mode 0700, files 0600)."""
    folder = run_dir / "secrets"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    creds = [new_credentials(m) for m in (RECORDER, LAUNCHER, *config.module_ids)]
    members = {}
    for c in creds:
        members[c.user] = folder / f"{c.user}.cred"
        write_credentials(members[c.user], c)
    dictionary = folder / "hub.dict"
    write_dictionary(dictionary, creds)
    return Secrets(folder, dictionary, members)


def lock_dir() -> Path:
    """Where the hub-port locks live: ``$XDG_RUNTIME_DIR/artpark-swarm``, else
    ``<tmp>/artpark-swarm-<uid>`` (one user's runs exclude each other; another user's hub is
    seen by :func:`check_hub_ports` once it listens)."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "artpark-swarm"
    return Path(tempfile.gettempdir()) / f"artpark-swarm-{os.getuid()}"


@contextlib.contextmanager
def claim_hub_ports(config: SwarmConfig, config_path: Path) -> Iterator[None]:
    """Hold the hub's ports for the whole run: an exclusive ``flock`` on one lock file per
    listen port (``hub-<proto>-<port>.lock`` under :func:`lock_dir`, taken at once or not at
    all), then :func:`check_hub_ports`. A second ``up`` on a port gets a one-line UserError
    however close together the two start; the kernel drops the lock when this process ends,
    even by SIGKILL (its children then still hold the port: the bind check sees them)."""
    held: dict[Path, int] = {}
    try:
        for ep in config.zenoh.listen:
            port = endpoint_port(ep)
            if not port:
                continue
            path = lock_dir() / f"hub-{ep.partition('/')[0]}-{port}.lock"
            if path in held:
                continue
            try:
                path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
                fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW, 0o600)
            except OSError as exc:
                raise UserError(f"cannot create the hub lock {path}: "
                                f"{exc.strerror or exc}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                owner = os.read(fd, 32).decode(errors="replace").strip()
                os.close(fd)
                by = f" (pid {owner})" if owner.isdigit() else ""
                raise UserError(f"{config_path}: zenoh.listen: {ep} is taken by another "
                                f"'artpark-swarm up'{by}") from None
            held[path] = fd
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        check_hub_ports(config, config_path)
        yield
    finally:
        for fd in held.values():
            os.close(fd)


def last_log_line(child: Child, limit: int = 4096) -> str:
    """What a child said last about its failure: the last ERROR line of its log (a process may
    log more while it closes), else its last non-empty line ('' when there is none)."""
    try:
        with open(child.log_path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - limit))
            tail = f.read().decode(errors="replace")
    except OSError:
        return ""
    lines = [line.strip() for line in tail.splitlines() if line.strip()]
    errors = [line for line in lines if " ERROR " in line or line.startswith(("error", "usage"))
              or ": error: " in line]
    return (errors or lines or [""])[-1]


def start_child(spec: Launch, run_dir: Path, append: bool = False,
                forks: ForkServer | None = None) -> Child:
    """Write ``spec`` to ``RUN/launch/<name>.json`` and start its process — forked by
    ``forks`` where it can, else with ``Popen`` (``append``: a restart, whose output goes on in
    the same log)."""
    module = getattr(spec, "module", None)
    name = module or spec.role
    launch_path = run_dir / "launch" / f"{name}.json"
    write_launch(launch_path, spec)
    log_path = run_dir / "logs" / f"{name}.log"
    log = open(log_path, "ab" if append else "wb")  # noqa: SIM115 - closed once the run is over
    package = PACKAGE_OF_ROLE[spec.role]
    p = forks.spawn(package, launch_path, log_path) if forks is not None else None
    if p is None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        p = subprocess.Popen([sys.executable, "-m", package, str(launch_path)],
                             stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                             env=env, process_group=0)
    return Child(spec.role, module, name, p, log, log_path, spec, time.time())


def start_swarm(config: SwarmConfig, cfg_path: Path, run_dir: Path, children: list[Child],
                secrets: Secrets, *, spawn: bool, viewer_url: str | None,
                launcher: bool = True, recording_id: str | None = None,
                forks: ForkServer | None = None) -> None:
    """Coordinator (hub) first, then the recorder, then the modules, each appended to
    ``children`` as it starts (so that a failure half-way still stops those already running).
    With ``launcher`` the coordinator also waits for the launcher's token before the first step,
    so that the launcher hears the whole run; ``recording_id``: the run's one Rerun recording
    id (a restarted recorder continues it); ``forks``: the run's fork server."""
    (run_dir / "launch").mkdir(parents=True, exist_ok=True)
    children.append(start_child(CoordinatorLaunch(config=cfg_path, dictionary=secrets.dictionary,
                                                  wait_for_launcher=launcher), run_dir,
                                forks=forks))
    children.append(start_child(RecorderLaunch(config=cfg_path, rrd=run_dir / "recording.rrd",
                                               spawn=spawn, viewer_url=viewer_url,
                                               credentials=secrets.of(RECORDER),
                                               recording_id=recording_id), run_dir,
                                forks=forks))
    for m in config.modules:
        if not m.external:
            children.append(start_child(ModuleLaunch(config=cfg_path, module=m.id,
                                                     credentials=secrets.of(m.id)), run_dir,
                                        forks=forks))


def wait_all(children: list[Child], timeout: float) -> None:
    """Wait until every child has exited, at most ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while any(ch.alive() for ch in children) and time.monotonic() < deadline:
        time.sleep(0.02)


def wait_working(child: Child, timeout: float, idle: float) -> bool:
    """Wait up to ``timeout`` wall seconds for ``child`` to exit while it works; False when its
    main thread did not run for ``idle`` wall seconds meanwhile (:meth:`Child.still_for`: hung,
    stopped or deadlocked) — it is still there then."""
    deadline = time.monotonic() + timeout
    while child.alive() and time.monotonic() < deadline:
        if child.still_for() > idle:
            return False
        time.sleep(0.02)
    return True


def stop_children(children: list[Child], timeout: float = TERM_TIMEOUT) -> None:
    """SIGTERM every live child, then SIGKILL whoever is still there at the deadline."""
    for ch in children:
        ch.signal(signal.SIGTERM)
    wait_all(children, timeout)
    for ch in children:
        if ch.alive():
            ch.signal(signal.SIGKILL)
    for ch in children:
        ch.wait(5.0)


def failed(role: str, code: int | None) -> bool:
    """Whether a process that ended with ``code`` failed (a restart may help): killed by a
    signal, ended by its watchdog (:data:`~artpark_protocol.runtime.EXIT_BUSY`), or — a module
    or the recorder — an error exit other than 2 (its input was bad: a restart would fail the
    same way). The coordinator's own exits (0 assembled, 1 not, after its ``done``) are the
    run's end."""
    if code is None:
        return False
    if code < 0 or code == EXIT_BUSY:
        return True
    return role != "coordinator" and code not in (0, 2)


def ending(name: str, code: int | None) -> str:
    """How process ``name`` ended (``code``), in words, for the launcher's notes."""
    if code is not None and code < 0:
        return f"killed by signal {-code}"
    if code == EXIT_BUSY:
        return f"its main thread was busy in an endless loop: its stack is in logs/{name}.log"
    return f"exit {code}"


@dataclass
class Restart:
    """A restart due: which process, when (monotonic), its new launch spec."""

    name: str
    due: float
    spec: Launch


class Supervisor:
    """The restart policy of ``config.supervision`` over the run's children.

    :meth:`poll` notes every child that has ended; one that ended before the run was over
    (``over`` False) is started again after ``backoff`` · 2^(n − 1) wall seconds for its n-th
    restart, at most ``max_restarts`` times (``restart: on-failure``), with the spec
    ``respec`` gives (a coordinator resumes the run, a recorder continues in a new file);
    otherwise it is lost for good (:attr:`lost`). Every instance stays in :attr:`instances`
    for ``run.json``.
    """

    def __init__(self, config: SwarmConfig, run_dir: Path, children: list[Child],
                 forks: ForkServer | None = None) -> None:
        self.policy = config.supervision
        self.run_dir = run_dir
        self.forks = forks
        """the run's fork server, which starts the restarts too"""
        self.children = children
        self.instances: list[Child] = list(children)
        self.restarts: dict[str, int] = {}
        self.pending: list[Restart] = []
        self.lost: set[str] = set()
        """names given up: ended before the run was over, not restarted"""
        self.notes: list[str] = []
        """lines for the launcher to print (restarts, losses)"""
        self.cut: list[Path] = []
        """recording files whose recorder was killed (no footer: to repair)"""

    def current(self, name: str) -> Child | None:
        return next((c for c in self.children if c.name == name), None)

    def kill(self, name: str, why: str = "stalled") -> None:
        """SIGKILL a hung process (a module or the recorder: the coordinator reported it
        stalled; the coordinator: its hub stopped answering while its process lives, or its
        main thread did not run)."""
        ch = self.current(name)
        if ch is not None and not ch.killed and ch.alive():
            ch.signal(signal.SIGKILL)
            ch.killed = True
            self.notes.append(f"{name} {why}: killed")

    def poll(self, over: bool, respec: Callable[[Child], Launch]) -> bool:
        """Note ended children, schedule or start restarts; True when something changed."""
        changed = False
        now = time.monotonic()
        for ch in self.children:
            if ch.ended is not None or ch.alive():
                continue
            ch.ended = time.time()
            changed = True
            code = ch.popen.returncode
            if failed(ch.role, code) and isinstance(ch.spec, RecorderLaunch):
                self.cut.append(ch.spec.rrd)
            if over or not failed(ch.role, code):
                continue
            n = self.restarts.get(ch.name, 0)
            how = ending(ch.name, code)
            if self.policy.restart == "on-failure" and n < self.policy.max_restarts:
                delay = self.policy.backoff * 2 ** n
                self.pending.append(Restart(ch.name, now + delay, respec(ch)))
                self.notes.append(f"{ch.name} ended ({how}); restart {n + 1} of "
                                  f"{self.policy.max_restarts} in {delay:g} s")
            else:
                self.lost.add(ch.name)
                self.notes.append(f"{ch.name} ended ({how}); not restarted")
        for r in [r for r in self.pending if r.due <= now]:
            self.pending.remove(r)
            if over:
                continue
            self.restarts[r.name] = self.restarts.get(r.name, 0) + 1
            new = start_child(r.spec, self.run_dir, append=True, forks=self.forks)
            old = self.current(r.name)
            if old is not None:
                old.log.close()
                self.children.remove(old)
            self.children.append(new)
            self.instances.append(new)
            self.notes.append(f"{r.name} restarted (pid {new.pid})")
            changed = True
        return changed

    def restarting(self, name: str) -> bool:
        return any(r.name == name for r in self.pending)

    def records(self) -> list[dict[str, object]]:
        return [c.record() for c in self.instances]


def stop_up(proc: subprocess.Popen[bytes], grace: float) -> None:
    """A child ``artpark-swarm up`` (a bench's trial) ended, or asked to stop — SIGTERM: it
    stops its swarm — and waited for; killed with its process group after ``grace`` s."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
