"""``artpark-swarm chaos``: its arguments, the pure parts of its report, and one real trial."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from artpark_swarm.chaos import (
    RECOVERY_EVENTS,
    PlannedKill,
    SeenEvent,
    Window,
    choose_target,
    count_restarts,
    draw_kills,
    expected_steps,
    instances,
    outcome_of,
    parse_window,
    recovery_of,
    total,
)
from artpark_swarm.recordings import missing_ranges, recorded_steps, recording_files

ROOT = Path(__file__).resolve().parents[1]
CHAOS_PORTS = range(7800, 7900)
"""Zenoh ports of this file's swarm runs."""
TRIAL_FIELDS = {
    "trial", "run_dir", "exit_code", "timed_out", "reason", "outcome", "assembled", "chain",
    "lost", "steps", "steps_basis", "sim_time", "wall_time", "loop_wall_time",
    "sim_time_source", "kills", "processes", "restarts", "recordings", "recordings_verified",
    "recordings_total", "steps_missing", "steps_missing_ranges", "recording_read_errors",
    "left_running", "left_running_names"}
KILL_FIELDS = {"planned_sim_time", "kind", "target", "role", "pid", "sim_time", "wall_time",
               "killed", "note", "restart_after_s", "event", "event_after_s", "recovery_s",
               "recovery_via"}
TOTAL_FIELDS = {"trials", "assembled_full", "assembled_reduced", "not_assembled",
                "kills_planned", "kills_done", "lost_modules", "restarts", "recovered",
                "recovery_median_s", "recovery_max_s", "recordings_verified",
                "recordings_total", "steps_missing", "left_running", "timed_out"}


def cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "chaos", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          stdin=subprocess.DEVNULL)


CFG = "configs/3mod.yaml"


@pytest.mark.parametrize("args", [
    [],
    ["configs/no-such.yaml"],
    [CFG, "--trials", "0"],
    [CFG, "--trials", "x"],
    [CFG, "--trials", "5000"],
    [CFG, "--kill", "everything"],
    [CFG, "--kill", "module,module"],
    [CFG, "--kill", ""],
    [CFG, "--kills-per-trial", "0"],
    [CFG, "--kills-per-trial", "101"],
    [CFG, "--restart", "sometimes"],
    [CFG, "--window", "0.5"],
    [CFG, "--window", "0.7,0.2"],
    [CFG, "--window", "0.2,1.5"],
    [CFG, "--window", "1s,0.5"],
    [CFG, "--window", "-1s,2s"],
    [CFG, "--window", "nan,0.5"],
    [CFG, "--window", "2s,1e9s"],  # beyond sim.duration
    [CFG, "--seed", "-1"],
    [CFG, "--trial-timeout", "0"],
    [CFG, "--out", "/proc/no/such/dir"],
])
def test_bad_arguments_exit_2_with_one_line(args: list[str]) -> None:
    r = cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_an_output_folder_of_an_earlier_run_is_refused(tmp_path: Path) -> None:
    (tmp_path / "trial-01").mkdir()
    r = cli(CFG, "--out", str(tmp_path))
    assert r.returncode == 2 and "trial-01" in r.stderr and len(r.stderr.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial-01"]  # nothing started


# -- pure parts -------------------------------------------------------------------------------


def test_window_in_fractions_or_sim_seconds() -> None:
    w = parse_window("0.1,0.6")
    assert w == Window(0.1, 0.6, seconds=False)
    assert w.sim_range(16.2) == pytest.approx((1.62, 9.72))
    s = parse_window(" 2s, 8.5s")
    assert s.seconds and s.sim_range(None) == (2.0, 8.5)
    assert parse_window("0.3,0.3").sim_range(10.0) == pytest.approx((3.0, 3.0))


def test_kill_draws_are_deterministic_per_seed_and_trial() -> None:
    kinds = ["module", "coordinator", "recorder"]
    a = draw_kills(7, 3, 5, 1.0, 4.0, kinds)
    assert a == draw_kills(7, 3, 5, 1.0, 4.0, kinds)  # the same seed and trial: the same kills
    assert a != draw_kills(8, 3, 5, 1.0, 4.0, kinds) != draw_kills(7, 4, 5, 1.0, 4.0, kinds)
    times = [k.sim_time for k in a]
    assert times == sorted(times) and all(1.0 <= t <= 4.0 for t in times)
    many = draw_kills(1, 1, 600, 0.0, 1.0, kinds)
    assert {k.kind for k in many} == set(kinds)
    assert all(0 <= k.pick < 1 for k in many)
    assert {k.kind for k in draw_kills(1, 1, 50, 0.0, 1.0, ["recorder"])} == {"recorder"}


def test_missing_steps_as_ranges() -> None:
    assert missing_ranges({0, 1, 2, 5, 6, 9}, 10) == [[3, 4], [7, 8]]
    assert missing_ranges(range(10), 10) == []
    assert missing_ranges(set(), 3) == [[0, 2]]
    assert missing_ranges({0, 1, 2, 99}, 0) == []


def write_rrd(path: Path, steps: list[int]) -> None:
    import rerun as rr

    rec = rr.RecordingStream("chaos-test", recording_id=path.stem)
    rec.set_sinks(rr.FileSink(path))
    rec.log("config", rr.TextDocument("static"), static=True)
    for k in steps:
        rec.set_time("step", sequence=k)
        rec.set_time("sim_time", duration=0.05 * k)
        rec.log("plots/x", rr.Scalars([float(k)]))
    rec.flush(timeout_sec=10.0)
    rec.disconnect()


def test_steps_are_read_back_from_every_recording_of_a_run(tmp_path: Path) -> None:
    write_rrd(tmp_path / "recording.rrd", [0, 1, 2, 3, 4, 8])
    write_rrd(tmp_path / "recording.1.rrd", [6, 7, 9])
    write_rrd(tmp_path / "recording.10.rrd", [11])
    (tmp_path / "other.rrd").write_bytes(b"")
    files = recording_files(tmp_path)
    assert [f.name for f in files] == ["recording.rrd", "recording.1.rrd", "recording.10.rrd"]
    present, errors = recorded_steps(files)
    assert errors == []
    assert missing_ranges(present, 12) == [[5, 5], [10, 10]]
    # a recording cut short (its recorder killed) is read as far as it goes, never raises
    whole = (tmp_path / "recording.rrd").read_bytes()
    (tmp_path / "recording.rrd").write_bytes(whole[: len(whole) * 2 // 3])
    present, _ = recorded_steps(recording_files(tmp_path))
    assert {6, 7, 9, 11} <= present


def test_restarts_count_the_instances_beyond_the_first_of_each_name() -> None:
    today = {"processes": [{"role": "coordinator", "module": None, "pid": 10, "log": "x"},
                           {"role": "recorder", "module": None, "pid": 11, "log": "x"},
                           {"role": "module", "module": "m1", "pid": 12, "log": "x"}]}
    procs = instances(today)
    assert [p["name"] for p in procs] == ["coordinator", "recorder", "m1"]
    assert all(p["start"] is None and p["end"] is None for p in procs)
    assert count_restarts(procs) == 0
    later = {"processes": [
        {"role": "module", "module": "m1", "name": "m1", "pid": 12, "start": 1.0, "end": 2.0,
         "exit": -9},
        {"role": "module", "module": "m1", "name": "m1", "pid": 20, "start": 2.5, "end": None,
         "exit": None},
        {"role": "module", "module": "m2", "name": "m2", "pid": 13, "start": 1.0, "end": None,
         "exit": None},
        {"role": "module", "module": "m1", "name": "m1", "pid": 30, "start": 4.0, "end": None,
         "exit": None}]}
    assert count_restarts(instances(later)) == 2
    assert instances(None) == [] and instances({"processes": [{"pid": "x"}]}) == []


def test_the_target_is_a_live_latest_instance_of_the_drawn_kind() -> None:
    procs = instances({"processes": [
        {"role": "coordinator", "name": "coordinator", "pid": 1},
        {"role": "recorder", "name": "recorder", "pid": 2},
        {"role": "module", "name": "m1", "pid": 3, "end": 5.0},
        {"role": "module", "name": "m1", "pid": 4},
        {"role": "module", "name": "m2", "pid": 5},
        {"role": "module", "name": "m3", "pid": 6}]})
    alive = {1, 2, 4, 5}.__contains__  # m3's process is gone
    mods = ["module"]
    assert choose_target(procs, PlannedKill(1.0, "module", 0.0), mods, alive)["pid"] == 4
    assert choose_target(procs, PlannedKill(1.0, "module", 0.99), mods, alive)["pid"] == 5
    assert choose_target(procs, PlannedKill(1.0, "recorder", 0.5), ["recorder"],
                         alive)["name"] == "recorder"
    # nothing of its kind lives: another of the chosen kinds; none at all: None
    assert choose_target(procs, PlannedKill(1.0, "module", 0.5), ["module", "coordinator"],
                         {1}.__contains__)["name"] == "coordinator"
    assert choose_target(procs, PlannedKill(1.0, "module", 0.5), mods, {1, 2}.__contains__) \
        is None


def test_recovery_prefers_the_coordinators_event_over_the_restart() -> None:
    kill = {"killed": True, "target": "m2", "pid": 13, "wall_time": 100.0}
    procs = instances({"processes": [
        {"role": "module", "name": "m2", "pid": 13, "start": 90.0},
        {"role": "module", "name": "m2", "pid": 21, "start": 100.75}]})
    before = SeenEvent("replan", 10, 0.5, 99.0)  # before the kill: not its recovery
    rejoined = SeenEvent("rejoined", 80, 4.0, 101.5)
    r = recovery_of(kill, procs, [before, SeenEvent("docked", 70, 3.5, 100.2), rejoined])
    assert r["restart_after_s"] == pytest.approx(0.75)
    assert r["event"] == "rejoined" and r["event_after_s"] == pytest.approx(1.5)
    assert r["recovery_via"] == "rejoined" and r["recovery_s"] == pytest.approx(1.5)
    r = recovery_of(kill, procs, [before])
    assert r["recovery_via"] == "restart" and r["recovery_s"] == pytest.approx(0.75)
    r = recovery_of(kill, instances({"processes": [{"role": "module", "name": "m2",
                                                     "pid": 13}]}), [])
    assert r["recovery_s"] is None and r["recovery_via"] is None
    assert recovery_of({"killed": False}, procs, [rejoined])["recovery_s"] is None
    assert set(RECOVERY_EVENTS) == {"replan", "rejoined", "resumed"}


def test_outcome_full_reduced_or_not_and_lost_absent_is_none() -> None:
    ids = ["m1", "m2", "m3"]
    assert outcome_of({"assembled": True, "chain": ids}, ids) == ("full", None)
    assert outcome_of({"assembled": True, "chain": ["m1", "m3"], "lost": ["m2"]}, ids) == (
        "reduced", ["m2"])
    assert outcome_of({"assembled": False, "chain": ["m1"], "lost": []}, ids) == (
        "not assembled", [])
    assert outcome_of(None, ids) == ("not assembled", None)
    # lost while docked: still in the chain, as a passive link — a reduced chain all the same
    assert outcome_of({"assembled": True, "chain": ids, "lost": ["m2"]}, ids) == (
        "reduced", ["m2"])


def test_expected_steps_from_the_summary_else_the_bus() -> None:
    assert expected_steps({"steps": 325}, 324) == (325, "summary")
    assert expected_steps({"steps": 0}, 86) == (87, "bus")  # the coordinator died: no result
    assert expected_steps({"steps": 0}, -1) == (0, "summary")
    assert expected_steps(None, -1) == (None, None)


def test_totals_count_outcomes_and_leave_absent_fields_none() -> None:
    def t(outcome: str, lost: list[str] | None, rec: float | None, left: int) -> dict[str, Any]:
        kill = {"killed": True, "recovery_s": rec}
        return {"outcome": outcome, "lost": lost, "kills": [kill, {"killed": False}],
                "restarts": None, "recordings_verified": 1, "recordings_total": 2,
                "steps_missing": None, "left_running": left, "timed_out": False}

    s = total([t("full", None, 1.0, 0), t("reduced", None, 3.0, 1),
               t("not assembled", None, None, 0)])
    assert set(s) == TOTAL_FIELDS
    assert (s["assembled_full"], s["assembled_reduced"], s["not_assembled"]) == (1, 1, 1)
    assert (s["kills_planned"], s["kills_done"], s["recovered"]) == (6, 3, 2)
    assert s["recovery_median_s"] == pytest.approx(2.0) and s["recovery_max_s"] == 3.0
    assert s["lost_modules"] is None and s["restarts"] is None and s["steps_missing"] is None
    assert s["left_running"] == 1 and s["recordings_total"] == 6


# -- one real trial ---------------------------------------------------------------------------


def free_chaos_port() -> int:
    for port in CHAOS_PORTS:
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    pytest.skip("no free port in 7800-7899")


def processes_of(folder: Path) -> list[int]:
    """Every live process whose command line names ``folder``."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if str(folder).encode() in (entry / "cmdline").read_bytes():
                    out.append(int(entry.name))
            except OSError:
                pass
    return out


def test_a_real_trial_kills_a_module_and_leaves_nothing_running(tmp_path: Path) -> None:
    data = yaml.safe_load((ROOT / CFG).read_text())
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{free_chaos_port()}"]
    data["swarm"] = f"chaos{os.getpid()}"
    cfg = tmp_path / "3mod.yaml"
    cfg.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    r = cli(str(cfg), "--trials", "1", "--kill", "module", "--restart", "never", "--seed", "3",
            "--json", "--out", str(out), timeout=180)
    try:
        assert r.returncode in (0, 1), r.stderr
        report = json.loads(r.stdout)  # exactly one object
        assert set(report) >= {"config", "seed", "kill", "kills_per_trial", "restart", "window",
                               "reference", "trials", "total"}
        assert report["kill"] == ["module"] and report["restart"] == "never"
        ref = report["reference"]  # the undisturbed run of the default window
        assert set(ref) == TRIAL_FIELDS and ref["kills"] == []
        assert ref["outcome"] == "full" and ref["steps_missing"] == 0
        assert ref["recordings_verified"] == ref["recordings_total"] >= 1
        assert report["window"]["sim_lo"] == pytest.approx(0.1 * ref["sim_time"], abs=1e-3)
        (trial,) = report["trials"]
        assert set(trial) == TRIAL_FIELDS and trial["sim_time_source"] == "bus"
        (kill,) = trial["kills"]
        assert set(kill) == KILL_FIELDS
        assert kill["killed"] is True and kill["role"] == "module"
        assert kill["target"] in {"m1", "m2", "m3"} and isinstance(kill["pid"], int)
        w = report["window"]
        assert w["sim_lo"] <= kill["planned_sim_time"] <= w["sim_hi"]
        assert kill["sim_time"] >= kill["planned_sim_time"] - 1e-9
        assert trial["left_running"] == 0 and report["total"]["left_running"] == 0
        assert set(report["total"]) == TOTAL_FIELDS and report["total"]["kills_done"] == 1
        assert (r.returncode == 0) == (trial["outcome"] in ("full", "reduced"))
        folder = out / "trial-01"
        assert json.loads((folder / "chaos-config.json").read_text())["supervision"][
            "restart"] == "never"
        run_info = json.loads((folder / "run.json").read_text())
        assert kill["pid"] in {p["pid"] for p in run_info["processes"]}
        assert (out / "table.txt").read_text().count("total") == 1
        assert json.loads((out / "chaos.json").read_text())["trials"] == report["trials"]
        assert processes_of(out) == []  # nothing of either trial is left running
    finally:
        for pid in processes_of(out):  # a failed test still leaves nothing behind
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
