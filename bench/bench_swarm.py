"""Benchmark: lockstep swarm steps per second vs the bare zenoh round trip.

One run prints one table. For 3, 8 and 16 modules it starts the real coordinator (the hub) and
one real module process each (beacon feedback, docking controller) — forked by a fork server as
``up`` starts them (:mod:`artpark_swarm.forkserver`) — runs a fixed number of lockstep steps and
takes the coordinator's own wall time of its step loop. The recorder is a stand-in (a liveliness
token held by this script, which also sends the recorder's progress at every tick: no Rerun)
unless ``--recorder`` asks for the real one, then both are measured. In the same run, the
floor: the bare zenoh round trip between two processes over the same topology (this script as
the hub router, a client process echoing), waited for as the swarm processes wait: FIFO channels
and a doorbell. The ratio is (wall time per lockstep step) / (one round trip): how many bare
round trips a step costs.

And the floor of the layout itself, per size: ``n`` bare client processes in lockstep with this
script as the hub. Each step the hub puts a payload of the size of a real Tick carrying ``n``
states; each client answers it with the bytes of a real state and of a real telemetry message
(encoded once beforehand: no decoding, no encoding, no simulation) and the hub waits for every
state. Its wall time a step bounds the real-time factor any swarm of ``n`` processes on this bus
could reach on this machine (``control_period`` / step); the CPU columns say where it goes.

    python bench/bench_swarm.py [--steps 600] [--sizes 3,8,16] [--recorder]

Loopback only; every process it starts is stopped before it exits.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from artpark_protocol.config import ZenohSettings, load_config  # noqa: E402
from artpark_protocol.ids import RECORDER  # noqa: E402
from artpark_protocol.keys import KeySpace  # noqa: E402
from artpark_protocol.launch import (  # noqa: E402
    CoordinatorLaunch,
    ModuleLaunch,
    RecorderLaunch,
)
from artpark_protocol.messages import (  # noqa: E402
    Event,
    ModuleState,
    Progress,
    RobotView,
    RunResult,
    Telemetry,
    Tick,
    TruthView,
    decode,
    encode,
)
from artpark_protocol.runtime import Backoff, Doorbell  # noqa: E402
from artpark_protocol.transport import open_session  # noqa: E402
from artpark_swarm.forkserver import ForkServer  # noqa: E402
from artpark_swarm.supervisor import Child, make_secrets, start_child, stop_children  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def swarm_config(n: int, steps: int, tmp: Path) -> Path:
    """``n`` modules in a row 1.5 m apart, far enough that the run ends at ``steps`` steps."""
    period = 0.05
    cfg = {
        "swarm": f"bench{n}x{os.getpid()}",
        "zenoh": {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        "sim": {"dt": 0.01, "control_period": period, "duration": steps * period, "seed": 1,
                "join_timeout": 120.0, "step_timeout": 30.0},
        "controller": {"name": "docking"},
        "perception": {"feedback": "beacons", "sigma_deg": 0.1},
        "modules": [{"id": f"m{i + 1}", "x": -1.5 * i, "y": 0.6 * (i % 2), "psi_deg": 0.0}
                    for i in range(n)],
        "assembly": {"head": "m1", "order": [f"m{i + 1}" for i in range(n)]},
    }
    path = tmp / f"bench{n}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT,  # noqa: SIM115
                            process_group=0)


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    for p in procs:
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def lockstep(n: int, steps: int, tmp: Path, real_recorder: bool) -> dict[str, float]:
    """Run ``n`` modules for ``steps`` lockstep steps; the coordinator's loop timing, read from
    its ``done`` event."""
    import zenoh

    cfg_path = swarm_config(n, steps, tmp)
    config = load_config(cfg_path)
    keys = KeySpace(config.swarm)
    run_dir = tmp / f"run{n}{'-rerun' if real_recorder else ''}"
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    (run_dir / "launch").mkdir(exist_ok=True)
    secrets = make_secrets(config, run_dir)
    server = ForkServer.start(run_dir)  # the children start as ``up`` starts them
    children: list[Child] = []
    done: Event | None = None
    try:
        children.append(start_child(CoordinatorLaunch(config=cfg_path,
                                                      dictionary=secrets.dictionary),
                                    run_dir, forks=server))
        as_recorder = config.zenoh.model_copy(update={"credentials": secrets.of(RECORDER)})
        with open_session(as_recorder) as s:
            events = s.declare_subscriber(keys.coordinator_event,
                                          zenoh.handlers.FifoChannel(1 << 14))
            if real_recorder:
                children.append(start_child(RecorderLaunch(
                    config=cfg_path, rrd=run_dir / "rec.rrd", credentials=secrets.of(RECORDER)),
                    run_dir, forks=server))
            else:  # a stand-in: its token, and its progress at every tick (no Rerun)
                clock = s.declare_subscriber(keys.clock, zenoh.handlers.FifoChannel(1 << 14))
                progress = s.declare_publisher(keys.progress)
                token = s.liveliness().declare_token(keys.alive(RECORDER))
            children += [start_child(ModuleLaunch(config=cfg_path, module=m,
                                                  credentials=secrets.of(m)), run_dir,
                                     forks=server)
                         for m in config.module_ids]
            deadline = time.monotonic() + 600
            while done is None and children[0].alive() and time.monotonic() < deadline:
                while not real_recorder and (tick := clock.try_recv()) is not None:
                    t = decode(str(tick.key_expr), tick.payload.to_bytes())
                    progress.put(encode(Progress(swarm=config.swarm, module=RECORDER,
                                                 step=t.step, sim_time=t.sim_time)))
                sample = events.try_recv()
                if sample is None:
                    time.sleep(0.0005 if not real_recorder else 0.005)
                    continue
                msg = decode(str(sample.key_expr), sample.payload.to_bytes())
                if isinstance(msg, Event) and msg.kind == "done":
                    done = msg
            if not real_recorder:
                token.undeclare()  # the stand-in leaves, as the recorder would on done
            children[0].popen.wait(timeout=60)
    finally:
        stop_children(children)
        for ch in children:
            ch.log.close()
        if server is not None:
            server.close()
    if done is None:
        raise RuntimeError(f"no result from the coordinator; see {run_dir / 'logs'}")
    r = RunResult.model_validate(done.data)
    assert r.loop_wall_time is not None
    return {"steps": r.steps, "wall": r.loop_wall_time, "rate": r.steps / r.loop_wall_time}


# ---------------------------------------------------------------------------------------------
# the floor: bare round trip


def pong(endpoint: str) -> int:
    """The echo process: every ``bench/ping`` sample goes straight back on ``bench/pong``."""
    return answer(endpoint, "bench/ping", {"bench/pong": None}, "bench/alive/pong")


def answer(endpoint: str, key: str, replies: dict[str, bytes | None], alive: str) -> int:
    """A client process that answers every sample on ``key`` with a put on each key of
    ``replies`` (its bytes; None: the sample's own), waiting as a module waits (FIFO channel
    and doorbell), its liveliness token ``alive`` up while it runs; until SIGTERM."""
    import zenoh

    stop_flag = {"stop": False}
    signal.signal(signal.SIGTERM, lambda *_: stop_flag.update(stop=True))
    block = zenoh.CongestionControl.BLOCK
    with open_session(ZenohSettings(connect=[endpoint])) as s:
        sub = s.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
        bell = Doorbell()
        s.declare_subscriber(key, bell.ring)
        pubs = [(s.declare_publisher(k, congestion_control=block), out)
                for k, out in replies.items()]
        token = s.liveliness().declare_token(alive)
        backoff = Backoff(bell=bell)
        while not stop_flag["stop"]:
            sample = sub.try_recv()
            if sample is None:
                backoff.wait()
                continue
            backoff.reset()
            got = sample.payload.to_bytes()
            for pub, out in pubs:
                pub.put(got if out is None else out)
        token.undeclare()
    return 0


def round_trip(n: int, tmp: Path) -> dict[str, float]:
    """Median and mean of ``n`` ping → pong round trips between this (hub) and a client."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    z = ZenohSettings(listen=[endpoint])
    payload = encode(Tick(swarm="bench", module="coordinator", step=1, sim_time=0.05))
    with open_session(z, hub=True) as s:
        alive = s.liveliness().declare_subscriber("bench/alive/pong",
                                                  zenoh.handlers.FifoChannel(16), history=True)
        sub = s.declare_subscriber("bench/pong", zenoh.handlers.FifoChannel(1024))
        bell = Doorbell()
        s.declare_subscriber("bench/pong", bell.ring)
        pub = s.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
        proc = start([str(Path(__file__).resolve()), "--pong", endpoint], tmp / "pong.log")
        try:
            deadline = time.monotonic() + 60
            while alive.try_recv() is None:
                if time.monotonic() > deadline:
                    raise RuntimeError("the echo process did not come up")
                time.sleep(0.01)
            backoff = Backoff(bell=bell)
            times = []
            for i in range(n + 100):
                t0 = time.perf_counter()
                pub.put(payload)
                while sub.try_recv() is None:
                    backoff.wait()
                backoff.reset()
                if i >= 100:  # warm-up
                    times.append(time.perf_counter() - t0)
        finally:
            stop([proc])
    return {"median": statistics.median(times), "mean": statistics.fmean(times)}


# ---------------------------------------------------------------------------------------------
# the floor of the layout: n bare clients in lockstep


PERIOD = 0.05
"""[s] the control period of the configs (and of :func:`swarm_config`)"""


def payloads(n: int, module: str = "m1") -> dict[str, bytes]:
    """Bytes the size of the real messages of an ``n``-module step: the Tick, one state, one
    telemetry (every field filled, as while docking)."""
    def state(m: str) -> ModuleState:
        return ModuleState(swarm="bench", module=m, step=123, sim_time=6.15,
                           q=[1.2345678901, -2.3456789012, 0.3456789012, -0.0456789012],
                           phase="docking", leader="m16")
    tel = Telemetry(swarm="bench", module=module, step=123, sim_time=6.15,
                    truth=TruthView(target_frame=[0.1234567, -1.2345678, 3.0123456],
                                    e=1.234567, theta1=0.1234567, theta2=-0.2345678,
                                    phi=0.0345678, heading_error=0.0123456),
                    robot=RobotView(controller="docking",
                                    bearings=[0.1234567, 1.2345678, -2.3456789],
                                    estimate=[1.2345678, -0.1234567, 0.0123456, 0.0345678],
                                    v=0.2345678, omega=-0.3456789, progress=1.3456789,
                                    resection_quality=0.0123456, position_std=0.0012345,
                                    clearance=0.456789))
    tick = Tick(swarm="bench", module="coordinator", step=124, sim_time=6.2,
                states=[state(f"m{i + 1}") for i in range(n)])
    return {"tick": encode(tick), "state": encode(state(module)), "telemetry": encode(tel)}


def bare_client(endpoint: str, module: str) -> int:
    """A module that does nothing: every ``bench/tick`` answered with the bytes of a telemetry
    and of a state message (:func:`answer`)."""
    out = payloads(1, module)
    return answer(endpoint, "bench/tick", {f"bench/telemetry/{module}": out["telemetry"],
                                           f"bench/state/{module}": out["state"]},
                  f"bench/alive/{module}")


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` (all its threads) so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bare_lockstep(n: int, steps: int, tmp: Path) -> dict[str, float]:
    """``n`` bare clients (:func:`bare_client`) stepped ``steps`` times in lockstep by this
    script as the hub (after 50 steps of warm-up): wall and CPU seconds."""
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tick = payloads(n)["tick"]
    with open_session(ZenohSettings(listen=[endpoint]), hub=True) as s:
        alive = s.liveliness().declare_subscriber("bench/alive/*",
                                                  zenoh.handlers.FifoChannel(256), history=True)
        states = s.declare_subscriber("bench/state/*", zenoh.handlers.FifoChannel(1 << 14))
        bell = Doorbell()
        s.declare_subscriber("bench/state/*", bell.ring)
        # the telemetry's readers (the recorder, the launcher) stand in here, and drop it
        tel = s.declare_subscriber("bench/telemetry/*", zenoh.handlers.RingChannel(1 << 14))
        pub = s.declare_publisher("bench/tick", congestion_control=zenoh.CongestionControl.BLOCK)
        procs = [start([str(Path(__file__).resolve()), "--bare-client", endpoint, f"m{i + 1}"],
                       tmp / f"bare{n}-{i + 1}.log") for i in range(n)]
        try:
            up: set[str] = set()
            deadline = time.monotonic() + 120
            while len(up) < n:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{n - len(up)} bare clients did not come up")
                while (a := alive.try_recv()) is not None:
                    up.add(str(a.key_expr))
                time.sleep(0.01)
            backoff = Backoff(bell=bell)
            warm_up = 50
            for k in range(warm_up + steps):
                if k == warm_up:
                    t0, hub0 = time.perf_counter(), time.process_time()
                    clients0 = sum(cpu_seconds(p.pid) for p in procs)
                pub.put(tick)
                got = 0
                while got < n:
                    if states.try_recv() is None:
                        backoff.wait()
                        continue
                    backoff.reset()
                    got += 1
                while tel.try_recv() is not None:
                    pass
            wall, hub = time.perf_counter() - t0, time.process_time() - hub0
            clients = sum(cpu_seconds(p.pid) for p in procs) - clients0
        finally:
            stop(procs)
    return {"steps": steps, "wall": wall, "hub_cpu": hub, "clients_cpu": clients}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=600, help="lockstep steps per size")
    p.add_argument("--sizes", default="3,8,16", help="module counts, comma separated")
    p.add_argument("--round-trips", type=int, default=2000)
    p.add_argument("--recorder", action="store_true", help="also measure with the real recorder")
    p.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    p.add_argument("--bare-client", nargs=2, metavar=("ENDPOINT", "ID"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.pong:
        return pong(args.pong)
    if args.bare_client:
        return bare_client(*args.bare_client)
    sizes = [int(x) for x in args.sizes.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as d:
        tmp = Path(d)
        rtt = round_trip(args.round_trips, tmp)
        rows = []
        for n in sizes:
            for real in ([False, True] if args.recorder else [False]):
                rows.append((n, real, lockstep(n, args.steps, tmp, real)))
        floors = [(n, bare_lockstep(n, args.steps, tmp)) for n in sizes]
    floor = rtt["median"]
    print(f"bare zenoh round trip (hub <-> client process, FIFO + doorbell): "
          f"median {floor * 1e6:.0f} us, mean {rtt['mean'] * 1e6:.0f} us "
          f"({args.round_trips} round trips)")
    print(f"cpus: {os.cpu_count()}, load average at the end: "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print()
    print("| modules | recorder   | steps | wall [s] | steps/s | ms/step | step / round trip |")
    print("|--------:|------------|------:|---------:|--------:|--------:|------------------:|")
    for n, real, r in rows:
        ms = 1000.0 * r["wall"] / r["steps"]
        print(f"| {n:7d} | {'rerun' if real else 'stand-in':10s} | {r['steps']:5d} | "
              f"{r['wall']:8.2f} | {r['rate']:7.0f} | {ms:7.2f} | "
              f"{(r['wall'] / r['steps']) / floor:17.1f} |")
    print()
    print(f"the floor of the layout: n bare clients in lockstep (no decoding, no work); "
          f"real-time factor ceiling = {PERIOD} s / step")
    print()
    print("| modules | steps | ms/step | CPU ms/step: clients | a client | hub "
          "| RTF ceiling |")
    print("|--------:|------:|--------:|---------------------:|---------:|----:"
          "|------------:|")
    for n, r in floors:
        per = 1000.0 / r["steps"]
        ms = r["wall"] * per
        print(f"| {n:7d} | {r['steps']:5d} | {ms:7.2f} | {r['clients_cpu'] * per:20.2f} | "
              f"{r['clients_cpu'] * per / n:8.3f} | {r['hub_cpu'] * per:.2f} | "
              f"{PERIOD * 1000 / ms:11.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
