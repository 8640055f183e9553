"""The fuzz bench, short: garbage and hostile messages from every role on a live swarm crash
nothing, leak nothing past the access control, and change nothing in the result."""

from __future__ import annotations

import pytest
import yaml
from test_drive import chain_config
from test_swarm import write_config

from artpark_protocol.config import load_config
from artpark_swarm.fuzz import (
    KILLABLE,
    RESTARTED_HUB_UNAUTHENTICATED,
    UNAUTHENTICATED,
    clean_run,
    comparable,
    fuzz_run,
    left_running,
)


def test_every_role_fuzzes_and_nothing_changes(tmp_path):
    cfg = write_config(tmp_path)
    config = load_config(cfg)
    clean = clean_run(cfg, tmp_path / "clean")
    rep = fuzz_run(config, cfg, tmp_path / "fuzz", n_garbage=300, n_hostile=100, seed=5)
    assert rep["exit_code"] == 0, rep["stderr"]
    roles = {r.role: r for r in rep["roles"]}
    assert not roles["unauthenticated"].connected
    for name, r in roles.items():
        if name != "unauthenticated":
            assert r.sent == 400 and r.leaked == 0, (name, r.leaks[:5])
    crashed = {n: p for n, p in rep["processes"].items() if p["crashed"]}
    assert not crashed
    assert rep["processes"]["coordinator"]["dropped"] > 0  # it did see and drop the garbage
    assert comparable(rep["summary"]) == comparable(clean)
    assert not left_running(tmp_path / "fuzz")


@pytest.fixture(scope="module")
def small_swarm(tmp_path_factory):
    """A 3-module config and its undisturbed summary."""
    tmp = tmp_path_factory.mktemp("small")
    cfg = write_config(tmp)
    return cfg, clean_run(cfg, tmp / "clean")


@pytest.mark.parametrize("kind", KILLABLE)
def test_a_process_killed_mid_flood_comes_back_and_the_run_goes_on(kind, small_swarm, tmp_path):
    """The coordinator (the hub), the recorder or a module is killed halfway through a module's
    flood, which goes on while ``up`` restarts it and the run steps on; the later roles flood
    too. It is restarted once and back, nothing crashes, nothing leaks, and the result is the
    undisturbed run's but for the kill's own fault record (a module: the same chain; it docks
    later, without its estimator's memory). Killing the recorder froze every module before:
    while the clock held for it, the flood of the module's motions filled the other modules'
    motion channels, and zenoh's thread, blocked on them, delivered no Tick again."""
    cfg, clean = small_swarm
    rep = fuzz_run(load_config(cfg), cfg, tmp_path / "fuzz", n_garbage=300, n_hostile=100,
                   seed=11, kill=kind)
    assert rep["exit_code"] == 0, rep["stderr"]
    assert rep["restarts"] == 1
    killed = rep["killed"]
    assert killed is not None and killed["back_after"] is not None
    roles = {r.role: r for r in rep["roles"]}
    assert roles["m3"].sent > 400  # (the role flooded on until the killed process was back)
    for name, r in roles.items():
        assert not r.connected if name.startswith(UNAUTHENTICATED) else r.leaked == 0, name
    assert (RESTARTED_HUB_UNAUTHENTICATED in roles) == (kind == "coordinator")
    assert not {n: p for n, p in rep["processes"].items() if p["crashed"]}
    assert comparable(rep["summary"], killed) == comparable(clean, killed)
    left = {"module": killed["name"], "sim_time": None, "kind": "left"}
    faults = [dict(f, sim_time=None) for f in rep["summary"]["faults"]]
    assert (left in faults) == (kind != "coordinator")  # (a resumed hub counts no fault)
    assert not left_running(tmp_path / "fuzz")


def test_a_faulty_leaders_live_forgeries_do_not_pull_the_chain_apart(tmp_path):
    """Mid-drive (from step 40, the chain 0.2 m on its way) every role floods every key with
    hostile messages at the live step too: from a module's credentials on its own keys that is
    a faulty module, its forged motions telling its follower that it stands where it started
    (its rear axle at 1e8 m/s, say). Nothing crashes, nothing leaks, and the followers drop
    the motions their leader cannot make: the couplers stay within the drive's 1 mm."""
    cfg = tmp_path / "drive.yaml"
    cfg.write_text(yaml.safe_dump(chain_config(
        {"speed": 0.1, "length": 1.5, "curvature": [[0.0, 0.0], [0.5, 1.0], [1.0, 0.0]]},
        start={"chain": ["m1", "m2", "m3"]})))
    config = load_config(cfg)
    rep = fuzz_run(config, cfg, tmp_path / "fuzz", n_garbage=200, n_hostile=400, seed=3,
                   at_step=40, live=True)
    assert not {n: p for n, p in rep["processes"].items() if p["crashed"]}
    for r in rep["roles"]:
        assert r.leaked == 0, (r.role, r.leaks[:5])
    assert rep["exit_code"] == 0, rep["stderr"]
    drive = rep["summary"]["phases"][0]
    assert drive["kind"] == "drive" and drive["ok"], drive
    assert drive["drive"]["max_gap"] < 1e-3
    assert not left_running(tmp_path / "fuzz")
