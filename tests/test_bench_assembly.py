"""``artpark-swarm bench-assembly``: its arguments, its statistics, and one tiny real run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from artpark_swarm.bench_assembly import (
    Trial,
    area_for,
    scatter_seeds,
    summarize,
    where_the_time_goes,
)
from artpark_swarm.summary import CPU_ROLES

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIELDS = {"trials", "assembled_rate", "clean_rate", "collisions", "sim_time_median",
          "sim_time_p95", "wall_time_median", "realtime_factor_median"}


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "artpark_swarm.cli", "bench-assembly", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.mark.parametrize("args", [
    ["--sizes", "1"],
    ["--sizes", "65"],
    ["--sizes", "3,x"],
    ["--sizes", ""],
    ["--sizes", "4,4"],
    ["--strategies", "fast"],
    ["--strategies", "parallel,parallel"],
    ["--strategies", ""],
    ["--trials", "0"],
    ["--trials", "1e9"],
    ["--trials", "5000"],
    ["--seed", "-1"],
    ["--out", "/proc/no/such/dir"],
])
def test_bad_arguments_exit_2_with_one_line(args):
    r = cli(*args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""


def trial(k: int, strategy: str, sim_time: float, assembled: bool = True,
          collisions: int = 0) -> Trial:
    return Trial(n=4, k=k, strategy=strategy, scatter_seed=k, assembled=assembled,
                 clean=assembled and not collisions, collisions=collisions, sim_time=sim_time,
                 wall_time=sim_time / 2, exit_code=0 if assembled else 1)


def test_statistics_and_the_speedup_pair_the_same_scatters():
    trials = [trial(0, "sequential", 100.0), trial(0, "parallel", 50.0),
              trial(1, "sequential", 90.0, collisions=2), trial(1, "parallel", 30.0),
              trial(2, "sequential", 400.0, assembled=False), trial(2, "parallel", 20.0)]
    out = summarize(trials, [4], ["parallel", "sequential"])
    seq = out["sizes"]["4"]["sequential"]
    assert seq["trials"] == 3 and seq["assembled_rate"] == pytest.approx(2 / 3)
    assert seq["clean_rate"] == pytest.approx(1 / 3) and seq["collisions"] == 2
    assert seq["sim_time_median"] == pytest.approx(95.0)  # assembled runs only
    assert seq["realtime_factor_median"] == pytest.approx(2.0)
    assert out["sizes"]["4"]["parallel"]["sim_time_p95"] == pytest.approx(48.0)
    assert out["speedup"]["4"] == pytest.approx(2.5)  # median of 2 and 3; scatter 2 unpaired
    assert summarize(trials, [4], ["sequential"])["speedup"]["4"] is None


def test_where_the_time_goes_takes_the_medians_of_the_runs_cpu():
    trials = [trial(k, "parallel", 40.0) for k in range(3)]
    for t, (wall, ms, up) in zip(trials, [(10.0, 8.0, 5.0), (20.0, 10.0, 7.0), (40.0, 30.0, 6.0)],
                                 strict=True):
        t.stepping_wall, t.start_up_cpu = wall, up
        t.cpu_ms_per_step = dict.fromkeys(CPU_ROLES, ms)
    trials.append(trial(3, "parallel", 40.0))  # an older run without the CPU counts
    spent = where_the_time_goes(trials, [4], ["parallel"])["4"]["parallel"]
    assert spent["stepping_realtime_factor"] == pytest.approx(2.0)  # 40 s in 10, 20, 40 s
    assert spent["cpu_ms_per_step"] == dict.fromkeys(CPU_ROLES, 10.0) | {"all": 40.0}
    assert spent["start_up_cpu"] == 6.0


def test_scatters_depend_on_seed_and_size_only():
    assert scatter_seeds(1, 8, 3) == scatter_seeds(1, 8, 5)[:3]
    assert scatter_seeds(1, 8, 3) != scatter_seeds(2, 8, 3) != scatter_seeds(1, 16, 3)
    w, h = area_for(64)
    assert w * h / 64 == pytest.approx(9 * 8 / 16, rel=1e-3)


def test_a_tiny_real_run_prints_the_json_and_writes_table_summary_and_png(tmp_path):
    r = cli("--sizes", "3", "--trials", "1", "--seed", "5", "--out", str(tmp_path), "--json",
            timeout=400)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)  # exactly one object
    assert set(out) == {"sizes", "speedup"}
    assert set(out["sizes"]) == {"3"} and set(out["sizes"]["3"]) == {"parallel", "sequential"}
    for st in ("parallel", "sequential"):
        s = out["sizes"]["3"][st]
        assert set(s) == FIELDS and s["trials"] == 1
        assert 0 <= s["assembled_rate"] <= 1 and 0 <= s["clean_rate"] <= s["assembled_rate"]
        assert s["wall_time_median"] > 0 and s["realtime_factor_median"] > 0
        if s["assembled_rate"]:
            assert s["sim_time_median"] > 0
    assert set(out["speedup"]) == {"3"}
    runs = {st: json.loads((tmp_path / "runs" / f"N3-0-{st}.json").read_text())
            for st in ("parallel", "sequential")}
    assert runs["parallel"]["scatter_seed"] == runs["sequential"]["scatter_seed"]
    assert (tmp_path / "assembly_time.png").read_bytes()[:8] == PNG_MAGIC
    assert "sequential" in (tmp_path / "table.txt").read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["sizes"] == out["sizes"] and len(summary["runs"]) == 2
    # where the time goes: each strategy's stepping and start-up, every role counted
    for st in ("parallel", "sequential"):
        spent = summary["where_the_time_goes"]["3"][st]
        assert spent["stepping_realtime_factor"] > 0 and spent["start_up_cpu"] > 0
        assert all(spent["cpu_ms_per_step"][role] > 0 for role in CPU_ROLES)
    assert "where the time goes" in (tmp_path / "table.txt").read_text()
