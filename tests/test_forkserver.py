"""The fork server (:mod:`artpark_swarm.forkserver`): real servers, real forked children.

A probe package (written to the test's folder, put on the server's path) stands in for a
process: it writes what it sees of itself to its log (stdout) as one JSON line, then exits with
a code of its own, or sleeps until it is signalled. Then a whole ``up`` run: every child forked,
the launcher's own, in its own group, with the command line a started child has; the server
gone afterwards. Waits are on conditions with deadlines; every process started is stopped.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_edges import launched, processes_of  # noqa: F401
from test_swarm import finish, pid_alive, run_pids, swarm_run, wait_for, write_config  # noqa: F401

from artpark_protocol.launch import ModuleLaunch
from artpark_swarm.forkserver import Forked, ForkServer
from artpark_swarm.supervisor import start_child

PROBE = '''
import json, os, random, signal, sys, time
from pathlib import Path

args = sys.argv[1:]
print(json.dumps({
    "pid": os.getpid(), "ppid": os.getppid(), "pgid": os.getpgid(0), "argv": args,
    "cmdline": [a for a in Path("/proc/self/cmdline").read_bytes().split(b"\\0")
                if a.strip()],
    "random": random.random(),
    "sigint": str(signal.getsignal(signal.SIGINT)),
    "stdin": sys.stdin.read(),
    "numpy_loaded": "numpy" in sys.modules,
}, default=lambda b: b.decode()), flush=True)
if args and args[0] == "sleep":
    time.sleep(120)
sys.exit(int(args[0]) if args and args[0].isdigit() else 0)
'''

PR_GET_CHILD_SUBREAPER = 37


def subreaper() -> bool:
    libc = ctypes.CDLL(None, use_errno=True)
    flag = ctypes.c_int(-1)
    assert libc.prctl(PR_GET_CHILD_SUBREAPER, ctypes.byref(flag), 0, 0, 0) == 0
    return bool(flag.value)


@pytest.fixture
def server(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[ForkServer]:
    """A fork server for a run folder in ``tmp_path`` that can import the probe package."""
    (tmp_path / "probe").mkdir()
    (tmp_path / "probe" / "__init__.py").write_text("")
    (tmp_path / "probe" / "__main__.py").write_text(PROBE)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [str(tmp_path), *filter(None, [os.environ.get("PYTHONPATH")])]))
    (tmp_path / "logs").mkdir()
    fs = ForkServer.start(tmp_path)
    if fs is None:
        pytest.skip("this process cannot be a child subreaper here")
    try:
        yield fs
    finally:
        fs.close()
        for pid in processes_of(tmp_path):
            os.killpg(pid, signal.SIGKILL)


def probe(fs: ForkServer, tmp_path: Path, name: str, arg: str) -> tuple[Forked, Path]:
    log = tmp_path / "logs" / f"{name}.log"
    log.write_bytes(b"")
    child = fs.spawn("probe", Path(arg), log)
    assert child is not None, (tmp_path / "logs" / "forkserver.log").read_text()
    return child, log


def said(log: Path) -> dict:
    wait_for(lambda: log.read_text().endswith("\n"), 30, f"{log.name} to speak")
    return json.loads(log.read_text().splitlines()[0])


def test_a_forked_child_is_ours_in_its_own_group_with_the_command_line_of_a_started_one(
        server, tmp_path):
    child, log = probe(server, tmp_path, "a", "3")
    assert child.wait(30) == 3  # its exit code, reaped here: it is this process's child
    seen = said(log)
    assert seen["pid"] == child.pid and seen["ppid"] == os.getpid()
    assert seen["pgid"] == child.pid  # a group of its own
    assert seen["argv"] == ["3"] and seen["stdin"] == ""
    assert seen["cmdline"] == [sys.executable, "-m", "probe", "3"]
    assert seen["numpy_loaded"]  # the server's imports came with the fork
    assert "default_int_handler" in seen["sigint"]  # Ctrl-C as in any Python program


def test_forked_children_do_not_share_the_servers_random_state(server, tmp_path):
    a, log_a = probe(server, tmp_path, "a", "0")
    b, log_b = probe(server, tmp_path, "b", "0")
    assert a.wait(30) == 0 and b.wait(30) == 0
    assert said(log_a)["random"] != said(log_b)["random"]


def test_a_forked_child_is_signalled_and_reaped_like_a_started_one(server, tmp_path):
    child, log = probe(server, tmp_path, "a", "sleep")
    said(log)
    assert child.poll() is None and pid_alive(child.pid)
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(0.2)
    child.terminate()
    assert child.wait(30) == -signal.SIGTERM
    assert not pid_alive(child.pid)


def test_the_server_starts_no_runtime_thread_and_ends_with_its_socket(server, tmp_path):
    child, _ = probe(server, tmp_path, "a", "0")  # (waits until it has imported)
    assert child.wait(30) == 0
    pid = server.popen.pid
    names = [(t / "comm").read_text().strip() for t in Path(f"/proc/{pid}/task").iterdir()]
    assert not any(n.startswith(("tokio", "jemalloc")) for n in names), names
    assert str(tmp_path) in Path(f"/proc/{pid}/cmdline").read_bytes().decode()
    assert subreaper()
    used = server.close()
    assert server.popen.returncode == 0 and not subreaper()
    assert used is not None and used > 0
    assert processes_of(tmp_path) == []


def test_without_a_server_a_child_is_started_as_before(server, tmp_path):
    server.popen.kill()
    server.popen.wait(30)
    (tmp_path / "launch").mkdir()
    spec = ModuleLaunch(config=tmp_path / "none.yaml", module="m1")
    child = start_child(spec, tmp_path, forks=server)
    try:
        assert isinstance(child.popen, subprocess.Popen)  # the server is gone: started
        assert child.record()["forked"] is False
        assert child.wait(30) and child.popen.returncode == 2  # (no such config)
    finally:
        child.log.close()
    assert "none.yaml" in child.log_path.read_text()


def test_retitle_refuses_a_title_longer_than_the_room_it_has():
    script = ("import sys\nfrom artpark_swarm.forkserver import retitle\n"
              "print(retitle(['x' * 100000]), retitle(['short', 'title']))\n"
              "print(open('/proc/self/cmdline', 'rb').read().rstrip(b'\\0').decode())")
    r = subprocess.run([sys.executable, "-c", script, "y" * 200], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    first, second = r.stdout.splitlines()
    assert first == "False True"
    assert second == "short\0title"


def test_every_child_of_a_run_is_forked_from_the_server_and_the_launchers_own(
        tmp_path, launched):  # noqa: F811
    cfg = write_config(tmp_path)
    out = tmp_path / "run"
    up = launched(cfg, out)
    seen: dict[int, tuple[int, int, list[str]]] = {}

    def all_seen() -> bool:
        for pid in run_pids(out):
            if pid in seen:
                continue
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            seen[pid] = (int(fields[1]), int(fields[2]),
                         [a.decode() for a in cmd if a.strip()])
        return len(seen) == 5 or up.poll() is not None

    wait_for(all_seen, 60, "the run's five children")
    code, summary, err = finish(up)
    assert code == 0 and summary["assembled"], err
    run = json.loads((out / "run.json").read_text())
    assert [p["forked"] for p in run["processes"]] == [True] * 5
    for p in run["processes"]:
        ppid, pgid, cmd = seen[p["pid"]]
        assert ppid == up.pid and pgid == p["pid"]
        package = {"module": "modules"}.get(p["role"], p["role"])
        assert cmd == [sys.executable, "-m", package, str(out / "launch" / f"{p['name']}.json")]
    assert "Traceback" not in (out / "logs" / "forkserver.log").read_text()
    assert processes_of(out) == []  # the server too
