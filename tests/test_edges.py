"""Edges of the command line, run as a user runs it (real subprocesses, real zenoh on loopback):
input that is not a file, a number or an endpoint; Ctrl-C at any moment of ``up``; a child
that fails before the run is under way; two ``up`` on one hub port at the same moment.

Waits are on conditions with deadlines; every process a test starts is stopped (the launcher's
whole tree, by the pids it lists in run.json and by the run folder in its children's command
lines).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml
from test_swarm import cli, pid_alive, run_pids, swarm_run, wait_for, write_config  # noqa: F401

from artpark_protocol.config import load_config
from artpark_swarm.progress import Progress
from artpark_swarm.supervisor import Child, wait_working
from artpark_swarm.up import cpu_use, failed_before_start

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cli(*args), capture_output=True, text=True, timeout=timeout)


def one_error_line(r: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def processes_of(run_dir: Path) -> list[int]:
    """Pids of live processes whose command line names ``run_dir`` (a run's children)."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if str(run_dir) in cmd and pid_alive(int(proc.name)):
            pids.append(int(proc.name))
    return pids


@pytest.fixture
def launched(swarm_run: Callable[..., subprocess.Popen]  # noqa: F811
             ) -> Iterator[Callable[..., subprocess.Popen]]:
    """``swarm_run`` (``artpark-swarm up CONFIG --out OUT --json``), and afterwards also every
    process still running from those run folders, even one run.json does not list, is killed."""
    outs: list[Path] = []

    def start(cfg: Path, out: Path, *extra: str, **kw: object) -> subprocess.Popen:
        outs.append(out)
        return swarm_run(cfg, out, *extra, **kw)

    try:
        yield start
    finally:
        for out in outs:
            for pid in processes_of(out):
                os.killpg(pid, signal.SIGKILL)


# ---------------------------------------------------------------------------------------------
# 1. numbers that are not numbers, or too large to run: refused before anything starts


@pytest.mark.parametrize(("field", "value"), [
    ("sim.duration", ".inf"), ("sim.realtime", ".inf"), ("sim.step_timeout", ".inf"),
    ("sim.join_timeout", ".inf"), ("sim.control_period", ".inf"),
    ("zenoh.connect_timeout", ".inf"), ("zenoh.connect_timeout", "1e300"),
    ("modules.0.x", "1e308"), ("sim.duration", "1e9"),
])
def test_numbers_a_run_cannot_take_exit_2_naming_the_field(tmp_path, field, value):
    """``up`` (``validate`` reads the same way: tests/test_config.py)."""
    data = yaml.safe_load(write_config(tmp_path).read_text())
    section, _, key = field.partition(".")
    if section == "modules":
        data["modules"][0]["x"] = "MARK"
    else:
        data.setdefault(section, {})[key] = "MARK"
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(data).replace("MARK", value))
    out = tmp_path / "run"
    r = run("up", str(cfg), "--out", str(out))
    assert r.returncode == 2, r.stderr
    line = one_error_line(r)
    assert f"{cfg}: {field}: " in line
    assert not out.exists()  # nothing started


# ---------------------------------------------------------------------------------------------
# 3. a config that is not a regular file, or that zenoh cannot take


def test_a_config_that_is_not_a_regular_file_exits_2(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    big = tmp_path / "big.yaml"
    big.write_text("swarm: s\n" + "#" * (2 << 20) + "\n")
    cases = [(fifo, "not a regular file (a FIFO)"), (tmp_path, "not a regular file (a directory)"),
             (Path("/dev/zero"), "not a regular file (a character device)"),
             (big, "too large for a config file")]
    for path, needle in cases:
        for command in ("validate", "up"):
            r = run(command, str(path), *(["--out", str(tmp_path / "o")] if command == "up"
                                          else []), timeout=30)
            assert r.returncode == 2, (path, command, r.stderr)
            assert needle in one_error_line(r)
    assert not (tmp_path / "o").exists()


def test_a_native_zenoh_file_zenoh_refuses_exits_2(tmp_path):
    native = tmp_path / "native.json5"
    native.write_text("{listen: {endpoints: 5}}\n")
    data = yaml.safe_load(write_config(tmp_path).read_text())
    data["zenoh"]["json5"] = str(native)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(data))
    for command in ("validate", "up"):
        r = run(command, str(cfg), *(["--out", str(tmp_path / "o")] if command == "up" else []))
        assert r.returncode == 2, r.stderr
        assert f"{cfg}: zenoh.json5: " in one_error_line(r)
    assert not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------------------------
# 5. a hub endpoint on the command line is checked like the config's


@pytest.mark.parametrize("endpoint", ["garbage", "tcp/garbage", "tcp/127.0.0.1:99999",
                                      "tcp/127.0.0.1:0", "bogus/127.0.0.1:7447"])
def test_module_connect_takes_only_an_endpoint(endpoint):
    r = run("module", str(ROOT / "configs" / "3mod.yaml"), "--id", "m1", "--connect", endpoint,
            timeout=30)
    assert r.returncode == 2, r.stderr
    assert "argument --connect: endpoint" in one_error_line(r)


# ---------------------------------------------------------------------------------------------
# 6. Ctrl-C at any moment of up


def maps(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return ""


PHASES: dict[str, Callable[[int, Path], bool]] = {
    # the CLI imports its commands (numpy comes with the first of them)
    "imports": lambda pid, out: "numpy" in maps(pid),
    # the config loads (pydantic comes only with it)
    "config": lambda pid, out: "pydantic_core" in maps(pid),
    # the run folder is being made: the hub port is claimed, no child yet
    "run folder": lambda pid, out: (out / "config.json").exists(),
    # the fork server is starting (it imports the processes' code), no child yet
    "fork server": lambda pid, out: (out / "logs" / "forkserver.log").exists(),
    # the coordinator has started, the launcher joins the bus, the others are not started
    "coordinator": lambda pid, out: (out / "logs" / "coordinator.log").exists(),
    # every child has started
    "run.json": lambda pid, out: (out / "run.json").exists(),
}


@pytest.mark.parametrize("phase", list(PHASES))
def test_ctrl_c_at_any_moment_of_up_exits_130_leaving_nothing(tmp_path, launched, phase):
    cfg = write_config(tmp_path)
    out = tmp_path / "run"
    p = launched(cfg, out)
    reached = PHASES[phase]
    wait_for(lambda: reached(p.pid, out) or p.poll() is not None, 60, phase)
    assert p.poll() is None, f"up ended before {phase}"
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if not line.startswith("[")]  # live event lines
    assert len(lines) == 1 and "interrupted" in lines[0], err
    for pid in run_pids(out):
        assert not pid_alive(pid), f"process {pid} left behind"
    assert processes_of(out) == []


SWALLOWED_CTRL_C = """
import os, signal, sys, time, weakref

from artpark_swarm import cli
from artpark_protocol.runtime import StopFlag


class Thing:
    pass


def ctrl_c_inside(_ref):  # Python swallows what a weakref callback raises
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(1)  # (the handler runs here, and raises)
    print("not interrupted")


thing = Thing()
ref = weakref.ref(thing, ctrl_c_inside)
del thing
print("fired", cli._ON_SIGINT.fired)
with StopFlag() as stop:
    print("stop", bool(stop))
sys.exit(cli.main(["validate", sys.argv[1]]))
"""


def test_a_ctrl_c_python_swallowed_still_stops_and_exits_130(tmp_path):
    """A Ctrl-C whose exception lands in a weakref callback (importlib's module locks have
    them: it happened to ``up`` once while its config loaded) is swallowed by Python. It is
    still remembered: no "Exception ignored" traceback, the loop that takes over SIGINT starts
    stopped, and the command exits 130 with its one line."""
    r = subprocess.run([sys.executable, "-c", SWALLOWED_CTRL_C, str(write_config(tmp_path))],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.stdout.splitlines()[:2] == ["fired True", "stop True"], (r.stdout, r.stderr)
    assert r.returncode == 130, r.stderr
    assert r.stderr == "artpark-swarm: interrupted\n"


# ---------------------------------------------------------------------------------------------
# 7. a child that fails before the run is under way ends it at once


def held_port() -> socket.socket:
    """A loopback port that is bound and listening: taken (close it after)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def test_a_coordinator_that_cannot_open_the_hub_fails_the_run_at_once(tmp_path, launched):
    # the native zenoh file moves the hub's listener to a port that is taken: only the
    # coordinator (a router, listening) can find that out, when it opens
    with held_port() as taken:
        native = tmp_path / "native.json5"
        native.write_text(json.dumps({"listen": {"endpoints": [
            f"tcp/127.0.0.1:{taken.getsockname()[1]}"]}}))
        cfg = write_config(tmp_path)  # join_timeout 60 s
        data = yaml.safe_load(cfg.read_text())
        data["zenoh"]["json5"] = str(native)
        cfg.write_text(yaml.safe_dump(data))
        out = tmp_path / "run"
        t0 = time.monotonic()
        p = launched(cfg, out)
        _, err = p.communicate(timeout=60)
        wall = time.monotonic() - t0
    assert p.returncode == 1, err
    assert wall < 20, f"took {wall:.1f} s"  # not the connect timeout, grace, join timeout
    last = err.strip().splitlines()[-1]
    assert last.startswith("artpark-swarm up: coordinator exited with code 1 before the run "
                           "started: ") and "cannot open the hub" in last, err
    assert "Traceback" not in err
    assert processes_of(out) == []
    info = json.loads((out / "run.json").read_text())
    assert info["finished"]["reason"] == "coordinator failed before the start"


def test_a_member_that_cannot_join_fails_the_run_at_once(tmp_path, launched):
    # in peer mode every member listens on peer_listen: a port that is taken fails each of them
    # when it opens its session, before it joins; the coordinator would wait 60 s for them
    with held_port() as taken:
        cfg = write_config(tmp_path)
        data = yaml.safe_load(cfg.read_text())
        data["zenoh"].update(mode="peer",
                             peer_listen=[f"tcp/127.0.0.1:{taken.getsockname()[1]}"])
        cfg.write_text(yaml.safe_dump(data))
        out = tmp_path / "run"
        t0 = time.monotonic()
        p = launched(cfg, out)
        _, err = p.communicate(timeout=60)
        wall = time.monotonic() - t0
    assert p.returncode == 1, err
    assert wall < 20, f"took {wall:.1f} s"
    last = err.strip().splitlines()[-1]
    assert " exited with code 1 before the run started: " in last, err
    assert "cannot join the swarm" in last
    assert "Traceback" not in err
    assert processes_of(out) == []
    for pid in run_pids(out):
        assert not pid_alive(pid)


@contextmanager
def running_children(tmp_path: Path, *scripts: tuple[str, str]) -> Iterator[list[Child]]:
    """Children (role, ``python -c`` script) in process groups of their own, sharing one log;
    whoever still runs afterwards is killed and reaped."""
    log = open(tmp_path / "c.log", "wb")  # noqa: SIM115 - closed below
    children = [Child(role, f"m{i}" if role == "module" else None,
                      f"m{i}" if role == "module" else role,
                      subprocess.Popen([sys.executable, "-c", script], stdout=log,
                                       process_group=0), log, tmp_path / "c.log")
                for i, (role, script) in enumerate(scripts, 1)]
    try:
        yield children
    finally:
        for ch in children:
            if ch.alive():
                os.killpg(ch.pid, signal.SIGKILL)
                ch.wait(30.0)
        log.close()


def test_a_child_is_reaped_with_its_exit_code_and_the_cpu_it_used(tmp_path):
    burn = ("import sys, time\nwhile time.process_time() < 0.3:\n    pass\n"
            "sys.exit(3)")
    with running_children(tmp_path, ("module", burn),
                          ("module", "import time; time.sleep(60)")) as (busy, idle):
        assert busy.cpu_now() is not None  # while it runs: from /proc
        assert busy.wait(30.0) and not busy.alive()
        assert busy.popen.returncode == 3
        assert busy.cpu is not None and 0.3 <= busy.cpu < 5.0
        assert busy.cpu_now() is None  # gone
        assert idle.alive() and idle.cpu is None
        idle.signal(signal.SIGKILL)
        assert idle.wait(30.0)
        assert idle.popen.returncode == -signal.SIGKILL and idle.cpu is not None


def test_waiting_for_a_child_to_finish_tells_a_working_one_from_a_hung_one(tmp_path):
    burn = "import time\nwhile time.process_time() < {}:\n    pass\n"
    with running_children(tmp_path, ("recorder", burn.format(1.0)),
                          ("recorder", burn.format(60.0))) as (busy, hung):
        assert wait_working(busy, 60.0, idle=0.5)  # it worked until it exited
        assert not busy.alive()
        hung.signal(signal.SIGSTOP)
        t0 = time.monotonic()
        assert not wait_working(hung, 60.0, idle=0.5)  # not run for 0.5 s: hung, still there
        assert time.monotonic() - t0 < 30.0 and hung.alive()


def test_the_cpu_account_splits_start_up_from_stepping(tmp_path):
    coord = exited_child(tmp_path, "coordinator", None, 0)
    m1, m2 = exited_child(tmp_path, "module", "m1", 0), exited_child(tmp_path, "module", "m2", 0)
    lost = exited_child(tmp_path, "recorder", None, 0)
    coord.cpu, coord.cpu_start = 3.0, 1.0
    m1.cpu, m1.cpu_start = 2.5, 0.5
    m2.cpu, m2.cpu_start = 1.5, None  # a restart: all of it is stepping
    cpu = cpu_use([coord, m1, m2, lost], steps=100, loop_wall_time=4.0, launcher_start=0.0)
    assert cpu["unknown"] == ["recorder"]
    assert cpu["start_up"]["coordinator"] == 1.0 and cpu["stepping"]["coordinator"] == 2.0
    assert cpu["start_up"]["modules"] == 0.5 and cpu["stepping"]["modules"] == 3.5
    assert cpu["modules_ms_per_step"] == 35.0
    assert cpu["stepping_total"] == pytest.approx(5.5 + cpu["stepping"]["launcher"], abs=1e-3)
    assert cpu["stepping_ms_per_step"] == pytest.approx(10 * cpu["stepping_total"], rel=1e-3)
    assert cpu["stepping_wall"] == 4.0


def exited_child(tmp_path: Path, role: str, module: str | None, code: int) -> Child:
    log_path = tmp_path / f"{module or role}.log"
    log = open(log_path, "wb")  # noqa: SIM115 - closed below
    p = subprocess.Popen([sys.executable, "-c",
                          f"import sys; print('last words'); sys.exit({code})"], stdout=log)
    p.wait(timeout=30)
    log.close()
    return Child(role, module, module or role, p, log, log_path)


def test_which_child_failed_before_the_start(tmp_path):
    cfg = load_config(write_config(tmp_path))
    m1 = exited_child(tmp_path, "module", "m1", 2)
    coord = exited_child(tmp_path, "coordinator", None, 1)
    ok = exited_child(tmp_path, "module", "m2", 0)
    progress = Progress(cfg)
    assert failed_before_start([ok, m1], progress) is m1  # never joined
    progress.joined.update({"coordinator", "m1"})
    assert failed_before_start([m1], progress) is None  # joined: the coordinator will tell
    progress.left.add("m1")
    assert failed_before_start([m1], progress) is m1  # ... and it said m1 left
    assert failed_before_start([coord], progress) is None  # it had announced members
    assert failed_before_start([coord], Progress(cfg)) is coord
    progress.started = True
    assert failed_before_start([coord, m1], progress) is None  # under way: its faults
    assert m1.popen.returncode == 2  # up exits 2 with it: the child said the input was bad


# ---------------------------------------------------------------------------------------------
# 8. two up on one port at the same moment


def test_two_ups_on_one_port_at_once_one_runs_the_other_exits_2(tmp_path, launched):
    cfg = write_config(tmp_path)  # the same swarm name and port for both
    outs = [tmp_path / "a", tmp_path / "b"]
    ps = [launched(cfg, out) for out in outs]
    results = [p.communicate(timeout=120) for p in ps]
    codes = sorted(p.returncode for p in ps)
    assert codes == [0, 2], [r[1] for r in results]
    winner = 0 if ps[0].returncode == 0 else 1
    loser = 1 - winner
    err = results[loser][1]
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(cfg) in lines[0] and "zenoh.listen" in lines[0], err
    assert not outs[loser].exists()  # it started nothing
    summary = json.loads(results[winner][0])
    assert summary["assembled"] and len(summary["chain"]) == 3 and not summary["faults"]
