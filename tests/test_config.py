"""Swarm config files: what loads, and the one-line error for everything that must not."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import yaml

from artpark_core.robot import Limits, RobotParams, Tolerance
from artpark_protocol.config import (
    MAX_MODULES,
    MAX_STEPS,
    MAX_SUBSTEPS,
    WORLD_BOUND,
    check_endpoint,
    config_schema,
    load_config,
)
from artpark_protocol.errors import UserError

ROOT = Path(__file__).resolve().parents[1]

BASE = {
    "swarm": "s1",
    "modules": [{"id": "m1", "x": 0.0, "y": 0.0}, {"id": "m2", "x": -1.0, "y": 0.5}],
}


def write(tmp_path: Path, data: object, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def merged(**over: object) -> dict:
    d = json.loads(json.dumps(BASE))
    d.update(over)
    return d


@pytest.mark.parametrize("name", ["3mod.yaml", "5mod.yaml"])
def test_shipped_configs_load(name):
    c = load_config(ROOT / "configs" / name)
    assert len(c.modules) >= 3
    assert c.perception.feedback == "beacons" and c.perception.sigma_deg > 0
    assert c.controller.name == "docking"
    for ep in (*c.zenoh.listen, *c.zenoh.connect):
        assert "127.0.0.1" in ep
    assert c.robot.limits.v_max is not None  # realistic limits
    for m in c.module_ids:
        assert c.robot_for(m).l1 > 0


def test_defaults_and_overrides(tmp_path):
    data = merged()
    data["modules"][1]["robot"] = {"l1": 0.15, "limits": {"v_max": 0.2}}
    c = load_config(write(tmp_path, data))
    assert c.robot_for("m1").l1 == c.robot.l1
    assert c.robot_for("m2").l1 == 0.15
    assert c.robot_for("m2").limits.v_max == 0.2
    assert c.robot_for("m2").limits.omega_max == c.robot.limits.omega_max  # deep merge
    assert c.sim.substeps == round(c.sim.control_period / c.sim.dt)
    assert c.with_overrides(seed=9).sim.seed == 9
    assert c.perception.estimator_name() in ("ekf", "resection")


def error_of(tmp_path: Path, data: object) -> str:
    path = write(tmp_path, data)
    with pytest.raises(UserError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    return msg[len(f"{path}: "):]


def test_missing_file(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize(("data", "expected"), [
    ("swarm: [a\n", "not YAML"),
    ("- just\n- a list\n", "not a YAML mapping"),
    (merged(extra=1), "extra: unknown key"),
    (merged(sim={"dtt": 0.1}), "sim.dtt: unknown key"),
    (merged(modules=[{"id": "m1", "x": 0, "y": 0, "z": 1}]), "modules.0.z: unknown key"),
    (merged(modules=[{"id": "m1", "x": 0, "y": 0}, {"id": "m2", "x": "far", "y": 0}]),
     "modules.1.x: Input should be a valid number"),
    (merged(modules=[{"id": "m1", "x": 0, "y": 0}, {"id": "m1", "x": 1, "y": 0}]),
     "modules.1.id: duplicate module id 'm1'"),
    (merged(modules=[{"id": "a/b", "x": 0, "y": 0}]), "modules.0.id"),
    (merged(modules=[]), "modules"),
    (merged(sim={"dt": 0}), "sim.dt: Input should be greater than 0"),
    (merged(sim={"dt": -0.01}), "sim.dt"),
    (merged(sim={"dt": 0.01, "control_period": 0.025}), "whole multiple of dt"),
    (merged(sim={"duration": 0}), "sim.duration"),
    (merged(controller={"name": "nonesuch"}), "controller: unknown controller 'nonesuch'"),
    (merged(controller={"name": "paper", "gains": [1, 2]}), "controller: controller 'paper'"),
    (merged(perception={"estimator": "magic"}), "perception.estimator: unknown estimator"),
    (merged(perception={"sigma_deg": -1}), "perception.sigma_deg"),
    (merged(perception={"feedback": "radar"}), "perception.feedback"),
    (merged(assembly={"head": "m7"}), "assembly.head: unknown module 'm7'"),
    (merged(assembly={"order": ["m1", "m9"]}), "assembly.order.1: unknown module 'm9'"),
    (merged(assembly={"order": ["m1"]}), "assembly.order: missing m2"),
    (merged(assembly={"order": ["m1", "m1"]}), "assembly.order.1: 'm1' listed twice"),
    (merged(assembly={"head": "m2", "order": ["m1", "m2"]}), "assembly.order.0"),
    (merged(robot={"l1": -0.1}), "robot.l1"),
    (merged(robot={"limits": {"phi_max_deg": 100}, "l1": 0.3, "l2": 0.05}), "singularity"),
    (merged(zenoh={"listen": ["127.0.0.1:7447"]}), "zenoh.listen"),
    (merged(zenoh={"mode": "router"}), "zenoh.mode"),
])
def test_bad_configs_name_the_field(tmp_path, data, expected):
    assert expected in error_of(tmp_path, data)


def test_per_module_robot_override_errors_name_the_module(tmp_path):
    data = merged()
    data["modules"][1]["robot"] = {"l2": "long"}
    assert error_of(tmp_path, data).startswith("modules.1.robot.l2:")
    data["modules"][1]["robot"] = {"wheels": 6}
    assert "modules.1.robot.wheels: unknown key" in error_of(tmp_path, data)


def test_initial_body_angle_beyond_the_joint_limit(tmp_path):
    data = merged()
    data["modules"][0]["phi_deg"] = 75
    assert "modules.0.phi_deg" in error_of(tmp_path, data)


def test_json5_path_must_exist(tmp_path):
    assert "zenoh.json5" in error_of(tmp_path, merged(zenoh={"json5": "missing.json5"}))


def test_schema_describes_every_key_and_forbids_unknown_ones():
    schema = config_schema()
    json.dumps(schema)
    assert set(schema["required"]) == {"swarm", "modules"}
    objects = [schema, *schema["$defs"].values()]
    for obj in objects:
        if obj.get("type") != "object":
            continue
        assert obj.get("additionalProperties") is False, obj["title"]
        for name, prop in obj["properties"].items():
            assert prop.get("description"), f"{obj['title']}.{name} has no description"
    # the robot section is the core's own dataclasses, field for field
    for cls in (RobotParams, Limits, Tolerance):
        props = schema["$defs"][cls.__name__]["properties"]
        assert set(props) == {f.name for f in dataclasses.fields(cls)}


@pytest.mark.parametrize(("robot", "expected"), [
    ({"l2": float("inf")}, "robot.l2: must be finite"),
    ({"width": 0}, "robot.width: must be > 0"),
    ({"limits": {"v_max": -1}}, "robot.limits.v_max: must be > 0"),
    ({"limits": {"phi_max_deg": 180}}, "robot.limits.phi_max_deg: must be < 180"),
    ({"tolerance": {"position": 0}}, "robot.tolerance.position: must be > 0"),
    ({"tolerance": {"aim": 0.006}}, "robot.tolerance.aim: must be < position (0.005)"),
    ({"tolerance": {"position": 0.002, "aim": 0.002}}, "robot.tolerance.aim: must be < position"),
    ({"tolerance": {"aim": 0}}, "robot.tolerance.aim: must be > 0"),
    ({"beacons": [[0, 0], [0, 0], [1, 0]]}, "robot.beacons: beacons 0 and 1 coincide"),
    ({"beacons": [[0, 0], [1, 0]]}, "robot.beacons"),
])
def test_robot_errors_name_the_field(tmp_path, robot, expected):
    assert expected in error_of(tmp_path, merged(robot=robot))


# ---------------------------------------------------------------------------------------------
# edges: what a config must not be


def at(data: dict, path: str, value: object) -> dict:
    """``data`` with ``value`` set at the dotted ``path`` (list indices as numbers)."""
    d = json.loads(json.dumps(data))
    cur: object = d
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    for k in keys[:-1]:
        cur = cur.setdefault(k, {}) if isinstance(cur, dict) else cur[k]  # type: ignore[union-attr]
    cur[keys[-1]] = value  # type: ignore[index]
    return d


NUMBER_FIELDS = [
    "sim.dt", "sim.control_period", "sim.duration", "sim.realtime", "sim.step_timeout",
    "sim.join_timeout", "zenoh.connect_timeout", "perception.sigma_deg", "perception.max_range",
    "modules.0.x", "modules.1.y", "modules.0.psi_deg", "modules.0.phi_deg", "robot.l1",
    "robot.l2", "robot.width", "robot.overhang", "robot.tolerance.position",
    "robot.tolerance.heading_deg", "robot.limits.v_max", "modules.1.robot.l1",
]


@pytest.mark.parametrize("value", [".inf", "-.inf", ".nan"])
@pytest.mark.parametrize("field", NUMBER_FIELDS)
def test_non_finite_numbers_are_refused_naming_the_field(tmp_path, field, value):
    text = yaml.safe_dump(at(merged(), field, 7.654321))
    assert text.count("7.654321") == 1
    assert error_of(tmp_path, text.replace("7.654321", value)).startswith(f"{field}: ")


def test_non_finite_gains_are_refused(tmp_path):
    text = yaml.safe_dump(merged(controller={"name": "paper", "gains": [1, 1, 1, 0.5]}))
    assert error_of(tmp_path, text.replace("- 0.5", "- .inf")).startswith("controller.gains.3:")


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("modules.0.x", 1e308, "modules.0.x: Input should be less than or equal to 10000"),
    ("modules.1.y", -1e4 - 1, "modules.1.y"),
    ("modules.0.psi_deg", 1e308, "modules.0.psi_deg"),
    ("sim.duration", 1e9, "sim.duration: 1e+09 s is 2e+10 steps"),
    ("sim.dt", 1e-12, "sim.dt: control_period / dt"),
    ("sim.step_timeout", 1e300, "sim.step_timeout: Input should be less than or equal to 86400"),
    ("sim.join_timeout", 86401, "sim.join_timeout"),
    ("zenoh.connect_timeout", 1e300, "zenoh.connect_timeout"),
    ("zenoh.connect_timeout", 1e-9, "zenoh.connect_timeout"),
    ("sim.realtime", 1e-300, "sim.realtime: must be 0 (lockstep) or within 0.001 to 1000"),
    ("sim.realtime", 1e9, "sim.realtime"),
])
def test_magnitudes_are_bounded_before_anything_runs(tmp_path, field, value, needle):
    assert needle in error_of(tmp_path, at(merged(), field, value))


def test_the_bounds_themselves_are_accepted(tmp_path):
    data = at(at(merged(), "modules.0.x", 1e4), "modules.1.y", -1e4)
    data["sim"] = {"dt": 0.01, "control_period": 0.05, "duration": 0.05 * MAX_STEPS,
                   "join_timeout": 86400, "realtime": 1e-3}
    c = load_config(write(tmp_path, data))
    assert c.sim.max_steps == MAX_STEPS


def test_too_many_modules(tmp_path):
    mods = [{"id": f"m{i}", "x": -float(i), "y": 0.0} for i in range(MAX_MODULES + 1)]
    assert error_of(tmp_path, merged(modules=mods)).startswith("modules:")


def test_an_initial_body_angle_at_the_singularity_is_refused_without_a_joint_limit(tmp_path):
    data = merged(robot={"l1": 0.3, "l2": 0.1, "limits": {"phi_max_deg": None}})
    data["modules"][0]["phi_deg"] = 120.0  # 0.1 + 0.3 cos 120° < 0
    assert "modules.0.phi_deg: 120.0 is at or beyond the singularity" in error_of(tmp_path, data)
    data["modules"][0]["phi_deg"] = 180.0
    assert error_of(tmp_path, data).startswith("modules.0.phi_deg:")


MUTATIONS = [float("inf"), float("-inf"), float("nan"), 1e308, -1e308, 1e300, 1e-300, 0.0, -1.0,
             10**30, 86400.0 * 2]


def numeric_leaves(data: object, path: str = "") -> list[str]:
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in numeric_leaves(v, f"{path}{k}.")]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in numeric_leaves(v, f"{path}{i}.")]
    if isinstance(data, int | float) and not isinstance(data, bool):
        return [path[:-1]]
    return []


def test_every_config_validate_accepts_is_one_every_process_can_read(tmp_path):
    """Fuzz every number of a shipped config: either one error line, or a config whose
    config.json (what each child reads) holds no null for a number, loads back the same, and
    whose run is of bounded size."""
    base = yaml.safe_load((ROOT / "configs" / "3mod.yaml").read_text())
    leaves = numeric_leaves(base)
    assert len(leaves) > 20
    accepted = 0
    for leaf in leaves:
        for value in MUTATIONS:
            path = tmp_path / "c.yaml"
            path.write_text(yaml.safe_dump(at(base, leaf, value)))
            try:
                c = load_config(path)
            except UserError as exc:
                assert "\n" not in str(exc) and str(exc).startswith(f"{path}: ")
                continue
            accepted += 1
            dumped = c.model_dump_json()
            optional = ("json5", "gains", "estimator", "credentials", "dictionary", "tls", "aim",
                        "start", "scenario")
            for name in optional:  # fields that are null when not given, not numbers
                dumped = dumped.replace(f'"{name}":null', "")
            assert "null" not in dumped, (leaf, value)
            dumped = c.model_dump_json()
            child = tmp_path / "config.json"
            child.write_text(dumped)
            assert load_config(child) == c, (leaf, value)
            assert c.sim.max_steps <= MAX_STEPS and c.sim.substeps <= MAX_SUBSTEPS
            assert all(abs(m.x) <= WORLD_BOUND and abs(m.y) <= WORLD_BOUND for m in c.modules)
    assert accepted > 0


@pytest.mark.parametrize(("text", "expected"), [
    ("swarm: a\nmodules: [{id: m1, x: 0, y: 0}]\nswarm: b\n",
     "line 3: duplicate key 'swarm' (first at line 1)"),
    ("swarm: a\nsim:\n  dt: 0.01\n  seed: 1\n  dt: 0.02\nmodules: [{id: m1, x: 0, y: 0}]\n",
     "line 5: duplicate key 'dt' (first at line 3)"),
    ("swarm: a\nmodules: [{id: m1, x: 0, y: 0, x: 5}]\n",
     "line 2, column 32: duplicate key 'x' (first at column 20)"),
])
def test_duplicate_keys_name_the_line(tmp_path, text, expected):
    assert error_of(tmp_path, text) == expected


def test_merge_keys_may_still_override(tmp_path):
    text = ("swarm: a\nrobot: &r {l1: 0.1, l2: 0.1}\n"
            "modules: [{id: m1, x: 0, y: 0, robot: {<<: *r, l1: 0.2}}]\n")
    assert load_config(write(tmp_path, text)).robot_for("m1").l1 == 0.2


@pytest.mark.parametrize(("text", "expected"), [
    ("swarm: a\nsim: {seed: " + "1" * 5000 + "}\nmodules: [{id: m1, x: 0, y: 0}]\n",
     "not YAML: Exceeds the limit"),
    ("swarm: a\nx: " + "[" * 3000 + "]" * 3000 + "\n", "not YAML"),
])
def test_yaml_python_cannot_build_is_one_line(tmp_path, text, expected):
    assert error_of(tmp_path, text).startswith(expected)


@pytest.mark.parametrize(("endpoints", "expected"), [
    ({"listen": ["tcp/garbage"]}, "zenoh.listen: endpoint 'tcp/garbage': the address must be"),
    ({"listen": ["tcp/127.0.0.1:99999"]}, "zenoh.listen: endpoint 'tcp/127.0.0.1:99999'"),
    ({"listen": ["foo/127.0.0.1:7447"]}, "zenoh.listen: endpoint 'foo/127.0.0.1:7447': unknown"),
    ({"connect": ["tcp/127.0.0.1:0"]}, "zenoh.connect: endpoint 'tcp/127.0.0.1:0'"),
    ({"listen": ["tcp/127.0.0.1:0"]}, "zenoh.listen: tcp/127.0.0.1:0: port 0 (any free port) "
                                      "needs zenoh.connect"),
])
def test_bad_endpoints_name_the_field(tmp_path, endpoints, expected):
    assert error_of(tmp_path, merged(zenoh=endpoints)).startswith(expected)


@pytest.mark.parametrize("ep", ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447",
                                "udp/127.0.0.1:7447", "tcp/127.0.0.1:7447#iface=lo",
                                "unixsock-stream//tmp/hub.sock"])
def test_good_endpoints(ep):
    assert check_endpoint(ep) == ep
