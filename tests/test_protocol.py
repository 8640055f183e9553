"""The swarm protocol: keys built and parsed, messages on the wire, zenoh configuration, launch
files (no processes, no network)."""

from __future__ import annotations

import json
import math
import threading
import time

import pytest
from test_swarm import wait_for  # tests/ is on pytest's path

from artpark_protocol import keys as K
from artpark_protocol.config import ZenohSettings
from artpark_protocol.errors import UserError
from artpark_protocol.launch import ModuleLaunch, RecorderLaunch, read_launch, write_launch
from artpark_protocol.messages import (
    Assignment,
    Chain,
    Event,
    ModuleState,
    Rejected,
    RobotView,
    RunResult,
    Telemetry,
    Tick,
    TruthView,
    decode,
    encode,
    kind_of,
)
from artpark_protocol.runtime import DropCounter, Watchdog
from artpark_protocol.transport import zenoh_config

KS = K.KeySpace("s")

# ---------------------------------------------------------------------------------------------
# keys


@pytest.mark.parametrize(("key", "topic", "member", "sender"), [
    (KS.clock, K.CLOCK, None, "coordinator"),
    (KS.state("m1"), K.STATE, "m1", "m1"),
    (KS.telemetry("m2"), K.TELEMETRY, "m2", "m2"),
    (KS.module_event("m3"), K.MODULE_EVENT, "m3", "m3"),
    (KS.coordinator_event, K.COORDINATOR_EVENT, None, "coordinator"),
    (KS.assign("m4"), K.ASSIGN, "m4", "coordinator"),
    (KS.chain, K.CHAIN, None, "coordinator"),
    (KS.alive("recorder"), K.ALIVE, "recorder", "recorder"),
])
def test_every_key_parses_back_to_what_built_it(key, topic, member, sender):
    k = KS.parse(key)
    assert (k.swarm, k.topic, k.member, k.sender) == ("s", topic, member, sender)


@pytest.mark.parametrize("key", ["artpark/s/elsewhere", "other/s/clock", "artpark/s/module/m1",
                                 "artpark/s/module/m1/state/x", "artpark/s/coordinator/assign",
                                 "artpark/a*b/clock", "artpark/s/alive/m1/x", ""])
def test_keys_outside_the_key_space_are_refused(key):
    with pytest.raises(ValueError):
        K.parse_key(key)


def test_another_swarms_key_is_refused_by_the_swarms_key_space():
    with pytest.raises(ValueError, match="swarm 'x'"):
        KS.parse(K.KeySpace("x").state("m1"))


def test_keys_refuse_wildcards_and_separators():
    assert KS.state("m1") == "artpark/s/module/m1/state"
    for bad in ("a/b", "*", "m$", ""):
        with pytest.raises(ValueError):
            KS.state(bad)
    with pytest.raises(ValueError):
        K.KeySpace("a/b")


# ---------------------------------------------------------------------------------------------
# messages


def test_nan_travels_as_null_and_back():
    t = Telemetry(swarm="s", module="m1", step=2, sim_time=0.1, truth=TruthView(e=math.nan),
                  robot=RobotView(bearings=[0.1, math.nan, -0.2], estimate=[1, 2, 3, math.inf]))
    raw = encode(t)
    data = json.loads(raw)
    assert data["truth"]["e"] is None and data["robot"]["bearings"][1] is None
    assert data["robot"]["estimate"][3] is None
    back = decode(KS.telemetry("m1"), raw)
    assert isinstance(back, Telemetry)
    assert math.isnan(back.truth.e) and math.isnan(back.robot.bearings[1])
    assert back.robot.bearings[0] == 0.1


@pytest.mark.parametrize(("model", "key"), [
    (Tick(swarm="s", module="coordinator", step=0, sim_time=0.0), KS.clock),
    (ModuleState(swarm="s", module="m2", step=5, sim_time=0.25, q=[1, 2, 0.1, -0.2],
                 phase="docking", leader="m1"), KS.state("m2")),
    (Event(swarm="s", module="coordinator", step=1, sim_time=0.05, kind="docked",
           data={"follower": "m2"}), KS.coordinator_event),
    (Event(swarm="s", module="m2", step=1, sim_time=0.05, kind="started"), KS.module_event("m2")),
    (Assignment(swarm="s", module="coordinator", step=1, sim_time=0.05, to="m2", task="dock",
                leader="m1"), KS.assign("m2")),
    (Chain(swarm="s", module="coordinator", step=3, sim_time=0.15, head="m1",
           links=[("m2", "m1")], order=["m1", "m2"]), KS.chain),
])
def test_round_trip_on_its_key(model, key):
    assert decode(key, encode(model)) == model


STATE_M1 = {"swarm": "s", "module": "m1", "step": 0, "sim_time": 0, "q": [0, 0, 0, 0],
            "phase": "idle"}
ASSIGN_M2 = {"swarm": "s", "module": "coordinator", "step": 0, "sim_time": 0, "to": "m2",
             "task": "idle"}


@pytest.mark.parametrize(("key", "payload"), [
    (KS.state("m1"), b"\x00\x01garbage"),
    (KS.state("m1"), b'{"swarm": "s"}'),
    (KS.state("m1"), json.dumps({**STATE_M1, "module": "m2"})),  # m2 on m1's key
    (KS.state("m1"), json.dumps({**STATE_M1, "swarm": "x"})),  # another swarm
    (KS.state("m1"), json.dumps({**STATE_M1, "q": [0, 0, 0]})),  # bad field value
    (KS.state("m1"), json.dumps({**STATE_M1, "extra": 1})),  # unknown field
    (KS.clock, b'{"swarm":"s","module":"coordinator","step":-1,"sim_time":0}'),
    (KS.clock, b'{"swarm":"s","module":"m1","step":1,"sim_time":0}'),  # a module's tick
    (KS.assign("m1"), json.dumps(ASSIGN_M2)),  # addressed to m2, on m1's key
    (KS.assign("m2"), json.dumps({**ASSIGN_M2, "module": "m3"})),  # not from the coordinator
    (KS.alive("m1"), b"{}"),  # liveliness carries no payload
    ("artpark/s/elsewhere", b"{}"),
    ("other/s/clock", b"{}"),
])
def test_garbage_and_foreign_payloads_raise_value_error(key, payload):
    with pytest.raises(ValueError):
        decode(key, payload)


def test_decode_names_the_kind_of_each_drop():
    state = json.dumps(STATE_M1)
    for key, payload, kind in [
        ("artpark/s/elsewhere", b"{}", "foreign"),
        (KS.alive("m1"), b"{}", "foreign"),
        (KS.state("m1"), b"\x00garbage", "malformed"),
        (KS.state("m1"), json.dumps({**STATE_M1, "q": [0, 0]}), "malformed"),
        (KS.state("m2"), state, "misaddressed"),
        (KS.state("m1"), json.dumps({**STATE_M1, "swarm": "x"}), "misaddressed"),
        (KS.assign("m1"), json.dumps(ASSIGN_M2), "misaddressed"),
    ]:
        with pytest.raises(Rejected) as info:
            decode(key, payload)
        assert info.value.kind == kind
        assert kind_of(info.value) == kind
    assert kind_of(ValueError("plain")) == "malformed"


def test_a_module_key_cannot_carry_a_processes_id():
    """``module/coordinator/event`` would otherwise pass for the coordinator's own key."""
    done = Event(swarm="s", module="coordinator", step=0, sim_time=0.0, kind="done")
    with pytest.raises(Rejected) as info:
        decode("artpark/s/module/coordinator/event", encode(done))
    assert info.value.kind == "foreign"
    for member in ("coordinator", "recorder", "launcher"):
        for build in (KS.state, KS.telemetry, KS.module_event, KS.assign):
            with pytest.raises(ValueError, match="reserved"):
                build(member)
        with pytest.raises(ValueError):
            K.parse_key(f"artpark/s/coordinator/assign/{member}")
    assert decode(KS.coordinator_event, encode(done)) == done
    assert KS.parse(KS.alive("recorder")).member == "recorder"  # processes hold tokens


def test_drops_are_logged_once_per_kind(caplog):
    import logging

    log = logging.getLogger("t")
    drops = DropCounter(log)
    with caplog.at_level(logging.WARNING, logger="t"):
        for i in range(50):
            assert drops.reject("k", Rejected("future_step", f"tick {i}")) == (i == 0)
            drops.reject("k", Rejected("unknown_id", "zzz"))
        drops.reject("k", ValueError("no kind"))
        drops.drop("k", "said so")
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3
    assert "[future_step]" in lines[0] and "tick 0" in lines[0] and "#1 on k" in lines[0]
    assert "[unknown_id]" in lines[1] and "[malformed]" in lines[2]
    assert drops.count == 102
    assert drops.kinds == {"future_step": 50, "unknown_id": 50, "malformed": 2}
    assert drops.summary() == "102 dropped (future_step 50, unknown_id 50, malformed 2)"
    assert DropCounter(None).summary() == "0 dropped"


def test_a_run_result_survives_the_done_event():
    r = RunResult(assembled=True, reason="assembled", chain=["m1", "m2"], steps=3, sim_time=0.1)
    ev = Event(swarm="s", module="coordinator", step=2, sim_time=0.1, kind="done",
               text=r.reason, data=r.model_dump(mode="json"))
    back = decode(KS.coordinator_event, encode(ev))
    assert RunResult.model_validate(back.data) == r


# ---------------------------------------------------------------------------------------------
# launch files


def test_launch_files_round_trip_and_errors_name_the_file(tmp_path):
    spec = ModuleLaunch(config=tmp_path / "c.json", module="m1", connect=["tcp/127.0.0.1:7"])
    write_launch(tmp_path / "m1.json", spec)
    assert read_launch(tmp_path / "m1.json", ModuleLaunch) == spec
    with pytest.raises(UserError, match=r"m1\.json: role"):  # a module's file for a recorder
        read_launch(tmp_path / "m1.json", RecorderLaunch)
    (tmp_path / "bad.json").write_text('{"role": "module", "config": "c", "module": "a/b"}')
    with pytest.raises(UserError, match=r"bad\.json: module"):
        read_launch(tmp_path / "bad.json", ModuleLaunch)
    with pytest.raises(UserError, match="no such file"):
        read_launch(tmp_path / "missing.json", ModuleLaunch)


# ---------------------------------------------------------------------------------------------
# zenoh configuration


def test_zenoh_config_is_loopback_only_without_multicast():
    z = ZenohSettings(listen=["tcp/127.0.0.1:17999"])
    hub = zenoh_config(z, hub=True)
    assert json.loads(hub.get_json("mode")) == "router"
    assert json.loads(hub.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17999"]
    assert json.loads(hub.get_json("scouting/multicast/enabled")) is False
    member = zenoh_config(z)
    assert json.loads(member.get_json("mode")) == "client"
    assert json.loads(member.get_json("connect/endpoints")) == ["tcp/127.0.0.1:17999"]
    assert json.loads(member.get_json("listen/endpoints")) == []
    assert json.loads(member.get_json("scouting/multicast/enabled")) is False
    peer = zenoh_config(z.model_copy(update={"mode": "peer"}), connect=["tcp/127.0.0.1:1"])
    assert json.loads(peer.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert all("127.0.0.1" in e for e in json.loads(peer.get_json("listen/endpoints")))


def test_native_json5_file_is_the_base(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:18001"], '
                 'retry: { period_init_ms: 3000, period_max_ms: 9000, '
                 'period_increase_factor: 3 } } }')
    c = zenoh_config(ZenohSettings(json5=f))
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:18001"]  # file wins
    assert json.loads(c.get_json("connect/retry"))["period_init_ms"] == 3000
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False  # ours where unset
    # without a file a member tries a hub it cannot reach again far sooner than zenoh would
    # (its default: after 1 s, doubling up to 4 s; it leaves the key unset)
    ours = json.loads(zenoh_config(ZenohSettings()).get_json("connect/retry"))
    assert ours["period_max_ms"] < 1000


def test_a_native_file_cannot_switch_multicast_scouting_on(tmp_path):
    f = tmp_path / "z.json5"
    # a file that asks for multicast scouting (never opened here: only the config is built)
    f.write_text(json.dumps({"scouting": {"multicast": {"enabled": True}}}))
    c = zenoh_config(ZenohSettings(json5=f))
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False


def test_a_doorbell_rings_for_each_sample_and_the_sample_waits_in_its_channel() -> None:
    """Real zenoh on loopback: a hub and a client. The bell's callback subscriber is not kept
    by the caller (the processes do not keep it either): it must still ring."""
    import gc
    import socket
    import time

    import zenoh

    from artpark_protocol.runtime import Backoff, Doorbell
    from artpark_protocol.transport import open_session

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    z = ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"])
    with open_session(z, hub=True) as hub, open_session(z) as client:
        channel = hub.declare_subscriber("t/bell", zenoh.handlers.FifoChannel(16))
        bell = Doorbell()
        hub.declare_subscriber("t/bell", bell.ring)
        gc.collect()
        assert not bell.wait(0.05)  # nothing sent: it times out
        pub = client.declare_publisher("t/bell")
        deadline = time.monotonic() + 10.0
        while not bell.wait(0.05):  # until the client knows of the hub's subscriptions
            assert time.monotonic() < deadline, "no ring within 10 s"
            pub.put(b"warm-up")
        time.sleep(0.1)
        while channel.try_recv() is not None:
            pass
        bell.wait(0.0)
        for i in range(3):
            pub.put(b"x%d" % i)
            assert bell.wait(5.0)
            backoff, sample = Backoff(bell=bell, idle=5.0), channel.try_recv()
            while sample is None:  # the ring may come a moment before the sample
                backoff.wait()
                sample = channel.try_recv()
            assert sample.payload.to_bytes() == b"x%d" % i


def test_a_loop_that_found_work_sleeps_on_its_bell_at_once_and_polls_only_after_a_ring():
    from artpark_protocol.runtime import Backoff

    class Bell:
        def __init__(self, rings: list[bool]) -> None:
            self.rings, self.calls = rings, 0

        def wait(self, timeout: float) -> bool:
            self.calls += 1
            return self.rings.pop(0)

    bell = Bell([True, False, True])
    backoff = Backoff(bell=bell, idle=0.001)  # type: ignore[arg-type]
    backoff.wait()  # new: a yield first (a ring may have come before it was made) ...
    backoff.wait()  # ... and a nap ...
    assert bell.calls == 0
    backoff.wait()  # ... then the bell: rung
    backoff.wait()
    backoff.wait()  # after the ring: a yield and a nap again, then the bell: not rung
    assert bell.calls == 1
    backoff.wait()
    assert bell.calls == 2
    backoff.wait()  # not rung: straight back to the bell
    assert bell.calls == 3
    backoff.reset()  # work was found: the next message is a step away
    bell.rings.append(False)
    backoff.wait()
    assert bell.calls == 4


def spin_forever_here(flag: threading.Event) -> None:
    """A thread's endless loop (until ``flag``): what the watchdog is for."""
    while not flag.is_set():
        pass


@pytest.mark.parametrize("behaviour", ["spins", "sleeps", "spins_coming_round"])
def test_the_watchdog_takes_only_a_busy_thread_that_no_longer_comes_round(behaviour) -> None:
    """A thread that burns CPU without coming round is reported, once, with its stack; one that
    waits (no CPU: another rule's job) or that comes round however busy is not."""
    rounds = [0]
    started, release = threading.Event(), threading.Event()

    def work() -> None:
        started.set()
        if behaviour == "spins":
            spin_forever_here(release)
        elif behaviour == "sleeps":
            release.wait()
        else:
            while not release.is_set():
                rounds[0] += 1
                sum(range(1000))

    worker = threading.Thread(target=work, daemon=True)
    worker.start()
    assert started.wait(5)
    reports: list[str] = []
    with Watchdog(lambda: rounds[0], 0.5, reports.append, thread=worker.ident):
        if behaviour == "spins":
            wait_for(lambda: bool(reports), 10.0, "the watchdog's report")
            time.sleep(0.5)  # (it would report again within this, were it not once)
        else:
            # long enough for several timeouts, and for a spinning thread's CPU to count
            deadline = time.monotonic() + 2.0
            while time.monotonic() < deadline and not reports:
                time.sleep(0.05)
    release.set()
    worker.join(5)
    if behaviour == "spins":
        assert len(reports) == 1
        assert "without coming round" in reports[0] and "spin_forever_here" in reports[0]
    else:
        assert reports == []

