"""Benchmark: lockstep swarm steps per second vs the bare zenoh round trip.

One run prints one table. For 3, 8 and 16 modules it starts the real coordinator (the hub) and
one real module process each (beacon feedback, docking controller), runs a fixed number of
lockstep steps and takes the coordinator's own wall time of its step loop. The recorder is a
stand-in (a liveliness token held by this script, which also sends the recorder's progress at
every tick: no Rerun) unless ``--recorder`` asks for the
real one, then both are measured. In the same run, the floor: the bare zenoh round trip
between two processes over the same topology (this script as the hub router, a client process
echoing), waited for as the swarm processes wait: FIFO channels and a doorbell. The ratio
is (wall time per lockstep step) / (one round trip): how many bare round trips a step costs.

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
from artpark_protocol.messages import Event, Progress, RunResult, Tick, decode, encode  # noqa: E402
from artpark_protocol.runtime import Backoff, Doorbell  # noqa: E402
from artpark_protocol.transport import open_session  # noqa: E402
from artpark_swarm.supervisor import make_secrets, start_child, stop_children  # noqa: E402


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
    children = [start_child(CoordinatorLaunch(config=cfg_path, dictionary=secrets.dictionary),
                            run_dir)]
    done: Event | None = None
    try:
        as_recorder = config.zenoh.model_copy(update={"credentials": secrets.of(RECORDER)})
        with open_session(as_recorder) as s:
            events = s.declare_subscriber(keys.coordinator_event,
                                          zenoh.handlers.FifoChannel(1 << 14))
            if real_recorder:
                children.append(start_child(RecorderLaunch(
                    config=cfg_path, rrd=run_dir / "rec.rrd", credentials=secrets.of(RECORDER)),
                    run_dir))
            else:  # a stand-in: its token, and its progress at every tick (no Rerun)
                clock = s.declare_subscriber(keys.clock, zenoh.handlers.FifoChannel(1 << 14))
                progress = s.declare_publisher(keys.progress)
                token = s.liveliness().declare_token(keys.alive(RECORDER))
            children += [start_child(ModuleLaunch(config=cfg_path, module=m,
                                                  credentials=secrets.of(m)), run_dir)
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
    if done is None:
        raise RuntimeError(f"no result from the coordinator; see {run_dir / 'logs'}")
    r = RunResult.model_validate(done.data)
    assert r.loop_wall_time is not None
    return {"steps": r.steps, "wall": r.loop_wall_time, "rate": r.steps / r.loop_wall_time}


# ---------------------------------------------------------------------------------------------
# the floor: bare round trip


def pong(endpoint: str) -> int:
    """The echo process: every ``bench/ping`` sample goes straight back on ``bench/pong``."""
    import zenoh

    z = ZenohSettings(listen=[endpoint])
    stop_flag = {"stop": False}
    signal.signal(signal.SIGTERM, lambda *_: stop_flag.update(stop=True))
    with open_session(z) as s:
        sub = s.declare_subscriber("bench/ping", zenoh.handlers.FifoChannel(1024))
        pub = s.declare_publisher("bench/pong", congestion_control=zenoh.CongestionControl.BLOCK)
        token = s.liveliness().declare_token("bench/alive/pong")
        bell = Doorbell()
        s.declare_subscriber("bench/ping", bell.ring)
        backoff = Backoff(bell=bell)
        while not stop_flag["stop"]:
            sample = sub.try_recv()
            if sample is None:
                backoff.wait()
                continue
            backoff.reset()
            pub.put(sample.payload.to_bytes())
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=600, help="lockstep steps per size")
    p.add_argument("--sizes", default="3,8,16", help="module counts, comma separated")
    p.add_argument("--round-trips", type=int, default=2000)
    p.add_argument("--recorder", action="store_true", help="also measure with the real recorder")
    p.add_argument("--pong", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.pong:
        return pong(args.pong)
    sizes = [int(x) for x in args.sizes.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench_swarm_") as d:
        tmp = Path(d)
        rtt = round_trip(args.round_trips, tmp)
        rows = []
        for n in sizes:
            for real in ([False, True] if args.recorder else [False]):
                rows.append((n, real, lockstep(n, args.steps, tmp, real)))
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
