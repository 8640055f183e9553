"""Random scatters: the core's sampler, the config's ``modules: {scatter: ...}``, and the
``scatter`` command."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from artpark_core.contact import contacts
from artpark_core.robot import RobotParams
from artpark_core.scatter import ScatterError, packing_limit, reach, scatter_poses
from artpark_protocol.config import config_schema, load_config
from artpark_protocol.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


def scatter_config(tmp_path: Path, scatter: object, **over: object) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"swarm": "s", "modules": {"scatter": scatter}, **over}))
    return p


def test_reach_of_the_default_robot_is_its_rear_coupler_tip():
    r = RobotParams()
    assert reach(r) == pytest.approx(r.l1 + r.l2 + r.rear_coupler)  # 0.25 m


@pytest.mark.parametrize("seed", range(5))
def test_scatter_keeps_its_promises(seed):
    rng = np.random.default_rng(seed)
    poses = scatter_poses(30, 9.0, 8.0, 0.6, rng, RobotParams())
    assert poses.shape == (30, 3)
    assert np.all(np.abs(poses[:, 0]) <= 4.5) and np.all(np.abs(poses[:, 1]) <= 4.0)
    assert np.all((-np.pi <= poses[:, 2]) & (poses[:, 2] < np.pi))
    d = np.hypot(*(poses[:, None, :2] - poses[None, :, :2]).transpose(2, 0, 1))
    assert d[~np.eye(30, dtype=bool)].min() >= 0.6
    states = np.column_stack([poses, np.zeros(30)])
    assert contacts(states, [RobotParams()] * 30) == []  # no body touches another


def test_scatter_is_a_function_of_its_seed():
    a = scatter_poses(8, 5.0, 4.0, 1.0, np.random.default_rng(7), RobotParams())
    b = scatter_poses(8, 5.0, 4.0, 1.0, np.random.default_rng(7), RobotParams())
    c = scatter_poses(8, 5.0, 4.0, 1.0, np.random.default_rng(8), RobotParams())
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_impossible_scatters_say_so():
    with pytest.raises(ScatterError, match="min_separation"):
        scatter_poses(4, 5, 5, 0.5, np.random.default_rng(0), RobotParams())
    most = packing_limit(3, 3, 1.0)
    with pytest.raises(ScatterError, match=f"at most {most} fit"):
        scatter_poses(most + 1, 3, 3, 1.0, np.random.default_rng(0), RobotParams())
    with pytest.raises(ScatterError, match="could not place module"):  # jams below the bound
        scatter_poses(40, 4, 4, 0.6, np.random.default_rng(0), RobotParams())


def test_a_scatter_config_is_an_ordinary_module_list(tmp_path):
    c = load_config(scatter_config(tmp_path, {"n": 6, "area": [5, 4], "min_separation": 1.0,
                                              "seed": 3}))
    assert c.module_ids == [f"m{i}" for i in range(1, 7)]
    assert all(m.phi_deg == 0 and abs(m.x) <= 2.5 and abs(m.y) <= 2 for m in c.modules)
    assert c.robot_for("m6") == c.robot
    again = load_config(scatter_config(tmp_path, {"n": 6, "area": [5, 4], "seed": 3}))
    assert again.modules == c.modules  # min_separation defaults to 1.0
    other = load_config(scatter_config(tmp_path, {"n": 6, "area": [5, 4], "seed": 4}))
    assert other.modules != c.modules
    child = tmp_path / "config.json"  # what up hands its children: the explicit list
    child.write_text(c.model_dump_json())
    assert load_config(child) == c


@pytest.mark.parametrize(("scatter", "expected"), [
    ({"n": 1, "area": [5, 4]}, "modules.scatter.n: Input should be greater than or equal to 2"),
    ({"n": 65, "area": [50, 40]}, "modules.scatter.n: Input should be less than or equal to 64"),
    ({"n": 4, "area": [5, 0]}, "modules.scatter.area: each side must be > 0"),
    ({"n": 4, "area": [5]}, "modules.scatter.area.1: Field required"),
    ({"n": 4, "area": [5, 4], "min_separation": 0.3},
     "modules.scatter.min_separation: 0.3 m must exceed 0.5 m"),
    ({"n": 64, "area": [3, 3]}, "modules.scatter.n: 64 modules cannot be placed 1 m apart in "
                                "3 x 3 m (at most"),
    ({"n": 40, "area": [4, 4], "min_separation": 0.6},
     "modules.scatter.n: could not place module"),
    ({"n": 4, "area": [5, 4], "shape": "round"}, "modules.scatter.shape: unknown key"),
    ({"n": 4, "area": [5, 4], "seed": -1}, "modules.scatter.seed"),
])
def test_bad_scatters_name_the_field(tmp_path, scatter, expected):
    path = scatter_config(tmp_path, scatter)
    with pytest.raises(UserError) as exc:
        load_config(path)
    assert str(exc.value).startswith(f"{path}: {expected}"), str(exc.value)


def test_a_larger_robot_needs_a_larger_separation(tmp_path):
    path = scatter_config(tmp_path, {"n": 4, "area": [5, 4], "min_separation": 0.6},
                          robot={"l1": 0.2, "l2": 0.2})
    with pytest.raises(UserError, match="min_separation: 0.6 m must exceed 0.9 m"):
        load_config(path)


def test_schema_offers_the_scatter():
    modules = config_schema()["properties"]["modules"]
    listed, scatter = modules["anyOf"]
    assert listed["type"] == "array"
    inner = scatter["properties"]["scatter"]
    assert set(inner["properties"]) == {"n", "area", "min_separation", "seed"}
    assert inner["additionalProperties"] is False and scatter["additionalProperties"] is False
    assert all(p.get("description") for p in inner["properties"].values())


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "artpark_swarm.cli", *args],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


@pytest.mark.parametrize("name", ["16mod.yaml", "32mod.yaml"])
def test_shipped_scatter_configs_validate(name):
    r = cli("validate", f"configs/{name}")
    assert r.returncode == 0, r.stderr
    n = int(name[:2])
    assert r.stdout.startswith(f"OK configs/{name}: ") and f"{n} modules" in r.stdout
    c = load_config(ROOT / "configs" / name)
    assert len(c.modules) == n
    w, h = yaml.safe_load((ROOT / "configs" / name).read_text())["modules"]["scatter"]["area"]
    assert 4.0 <= w * h / n <= 5.0  # the same density, ~4.5 m² a module


def test_scatter_command_writes_the_config_the_scatter_stands_for(tmp_path):
    out = tmp_path / "s.yaml"
    r = cli("scatter", "--n", "5", "--area", "6x4", "--seed", "9", "--base", "configs/5mod.yaml",
            "--out", str(out))
    assert r.returncode == 0, r.stderr
    written = load_config(out)
    assert written.swarm == "five" and written.sim.seed == 5  # the base's settings
    same = load_config(scatter_config(tmp_path, {"n": 5, "area": [6, 4], "seed": 9}))
    assert written.modules == same.modules
    assert isinstance(yaml.safe_load(out.read_text())["modules"], list)
    r = cli("scatter", "--n", "3", "--area", "4x3")
    assert r.returncode == 0 and yaml.safe_load(r.stdout)["swarm"] == "scatter3"


@pytest.mark.parametrize(("args", "needle"), [
    (["--n", "1", "--area", "4x3"], "--n: "),
    (["--n", "64", "--area", "3x3"], "--n: 64 modules cannot be placed"),
    (["--n", "4", "--area", "4"], "--area"),
    (["--n", "4", "--area", "4x-3"], "--area: each side"),
    (["--n", "4", "--area", "4x3", "--min-separation", "0.1"], "--min-separation: "),
    (["--n", "4", "--area", "4x3", "--seed", "-2"], "--seed"),
    (["--n", "4", "--area", "4x3", "--base", "/no/such.yaml"], "no such file"),
])
def test_scatter_command_bad_input_is_one_line_exit_2(args, needle):
    r = cli("scatter", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr
    assert r.stdout == ""
