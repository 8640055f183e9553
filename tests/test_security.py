"""Only the swarm on the bus: every session authenticates, and each role may publish only its
own keys (real processes, real zenoh on loopback, the hub's own access-control list)."""

from __future__ import annotations

import json
import stat
import time
from pathlib import Path

import pytest
from test_swarm import finish, load_config, swarm_run, wait_started, write_config  # noqa: F401

from artpark_protocol.keys import KeySpace
from artpark_protocol.messages import (
    Assignment,
    Event,
    ModuleState,
    Progress,
    Tick,
    encode,
)
from artpark_protocol.security import (
    Credentials,
    acl_config,
    new_credentials,
    write_credentials,
    write_dictionary,
)
from artpark_protocol.transport import open_session


def session_as(config, credentials: Path | None, timeout: float = 10.0):  # noqa: ANN001, ANN201
    z = config.zenoh.model_copy(update={"credentials": credentials, "connect_timeout": timeout})
    return open_session(z)


def test_secrets_are_private_and_never_on_a_command_line(tmp_path, swarm_run):  # noqa: F811
    cfg = write_config(tmp_path)
    out = tmp_path / "run"
    p = swarm_run(cfg, out, "--realtime", "4")
    wait_started(out)
    folder = out / "secrets"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    files = sorted(f.name for f in folder.iterdir())
    assert files == ["hub.dict", "launcher.cred", "m1.cred", "m2.cred", "m3.cred",
                     "recorder.cred"]
    passwords = []
    for f in folder.iterdir():
        assert stat.S_IMODE(f.stat().st_mode) == 0o600
        if f.suffix == ".cred":
            passwords.append(json.loads(f.read_text())["password"])
    assert len(set(passwords)) == len(passwords) and all(len(pw) >= 16 for pw in passwords)
    # no password in any process's command line, launch file or log
    run = json.loads((out / "run.json").read_text())
    cmdlines = [Path(f"/proc/{x['pid']}/cmdline").read_bytes() for x in run["processes"]]
    code, summary, err = finish(p)
    assert code == 0, err
    texts = [*(c.decode(errors="replace") for c in cmdlines),
             *(f.read_text() for f in (out / "launch").iterdir()),
             *(f.read_text() for f in (out / "logs").iterdir()),
             (out / "run.json").read_text(), (out / "config.json").read_text()]
    for pw in passwords:
        assert not any(pw in t for t in texts)


def test_strangers_cannot_connect_and_a_module_cannot_speak_for_others(tmp_path,
                                                                      swarm_run):  # noqa: F811
    import zenoh

    cfg = write_config(tmp_path)
    config = load_config(cfg)
    keys = KeySpace(config.swarm)
    out = tmp_path / "run"
    p = swarm_run(cfg, out, "--realtime", "1")
    wait_started(out)
    secrets = out / "secrets"
    # no credentials, a wrong password, a user the hub does not know: refused (while the
    # real launcher's credentials get in at the same moment)
    wrong = tmp_path / "wrong.cred"
    write_credentials(wrong, Credentials("m2", "not-the-password"))
    stranger = tmp_path / "stranger.cred"
    write_credentials(stranger, Credentials("mallory", "whatever-password"))
    for cred in (None, wrong, stranger):
        with pytest.raises(zenoh.ZError):
            session_as(config, cred, timeout=1.0).close()
        session_as(config, secrets / "launcher.cred").close()
    # m2's real credentials: its own keys go through, every other role's are dropped at the hub
    h = {"swarm": config.swarm, "step": 1, "sim_time": 0.05}
    forged = [
        (keys.state("m3"), ModuleState(**h, module="m3", q=[9.0, 9.0, 0, 0], phase="docked",
                                       docked_to="m2")),
        (keys.assign("m3"), Assignment(**h, module="coordinator", to="m3", task="idle")),
        (keys.clock, Tick(**{**h, "step": 10**9}, module="coordinator")),
        (keys.progress, Progress(**{**h, "step": 10**9}, module="recorder")),
        (keys.coordinator_event, Event(**h, module="coordinator", kind="done",
                                       text="forged")),
    ]
    with session_as(config, secrets / "launcher.cred") as observer, \
            session_as(config, secrets / "m2.cred") as m2:
        seen = observer.declare_subscriber(keys.all, zenoh.handlers.FifoChannel(1 << 16))
        alive = observer.liveliness().declare_subscriber(keys.alive_all,
                                                         zenoh.handlers.FifoChannel(256))
        marker = encode(Event(**h, module="m2", kind="probe", text="m2 may say this"))
        deadline = time.monotonic() + 20
        got_marker = False
        while not got_marker:  # until m2's own message is seen: the path is open
            assert time.monotonic() < deadline, "m2's own event never arrived"
            m2.put(keys.module_event("m2"), marker)
            for key, msg in forged:
                m2.put(key, encode(msg))
            token = m2.liveliness().declare_token(keys.alive("intruder"))
            time.sleep(0.2)
            token.undeclare()
            while (s := seen.try_recv()) is not None:
                payload = s.payload.to_bytes()
                if payload == marker:
                    got_marker = True
                assert payload not in [encode(m) for _, m in forged], str(s.key_expr)
        while (a := alive.try_recv()) is not None:
            assert str(a.key_expr) != keys.alive("intruder")  # m2 may hold only alive/m2
    code, summary, err = finish(p)
    assert code == 0, err  # the forged done, tick and assignment never reached anyone
    assert summary["assembled"] and not summary["faults"]


def test_the_acl_gives_each_module_only_its_own_keys():
    acl = acl_config(KeySpace("s"), ["m1", "m2"])
    rules = {r["id"]: r for r in acl["rules"]}
    assert acl["default_permission"] == "deny"
    policy = next(p for p in acl["policies"] if p["subjects"] == ["module-m1"])
    puts = [rules[r] for r in policy["rules"] if "put" in rules[r]["messages"]
            and rules[r]["flows"] == ["ingress"]]
    assert [k for r in puts for k in r["key_exprs"]] == ["artpark/s/module/m1/**"]
    tokens = [k for r in policy["rules"] for k in rules[r]["key_exprs"]
              if rules[r]["messages"] == ["liveliness_token"]]
    assert tokens == ["artpark/s/alive/m1"]
    # the observers publish nothing but the recorder its progress
    for p in acl["policies"]:
        for r in p["rules"]:
            if p["subjects"] in (["observers"], ["recorder"], ["launcher"]) and (
                    "put" in rules[r]["messages"] and rules[r]["flows"] == ["ingress"]):
                assert p["subjects"] == ["recorder"], r
                assert rules[r]["key_exprs"] == ["artpark/s/recorder/progress"]


def acl_bus(tmp_path: Path, ids: list[str]):  # noqa: ANN201
    """Zenoh settings on a free loopback port with the swarm's credentials for ``ids`` (a
    dictionary for the hub) and a function opening a member's session with its own."""
    import socket

    from artpark_protocol.config import ZenohSettings

    creds = {m: new_credentials(m) for m in ids}
    for m, c in creds.items():
        write_credentials(tmp_path / f"{m}.cred", c)
    write_dictionary(tmp_path / "dictionary", list(creds.values()))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    z = ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], dictionary=tmp_path / "dictionary")

    def member(m: str):  # noqa: ANN202
        return open_session(z.model_copy(update={"credentials": tmp_path / f"{m}.cred"}))

    return z, member


def serve(session, key: str, answer: bytes) -> None:  # noqa: ANN001
    session.declare_queryable(key, lambda query: query.reply(query.key_expr, answer))


def answers(session, key: str) -> list[bytes]:  # noqa: ANN001
    import zenoh

    return [r.ok.payload.to_bytes() for r in session.get(
        key, timeout=0.5, consolidation=zenoh.ConsolidationMode.NONE) if r.ok is not None]


def test_a_module_can_neither_answer_nor_ask_the_queries_of_another(tmp_path):
    """The two queries of a resume, on a hub with the swarm's own credentials and access
    control (real zenoh on loopback): m2's credentials serve m3's resume key (pretending to be
    the coordinator) and m3's status key (pretending to be m3), and ask both. m3's resume query
    gets the hub's answer and never m2's, the hub's status query m3's and never m2's, and m2's
    own queries (from a session of their own: a session answers its own queries itself, without
    the hub) get no answer at all."""
    ids = ["m1", "m2", "m3"]
    keys = KeySpace("s")
    z, member = acl_bus(tmp_path, ids)
    with open_session(z, hub=True, acl=acl_config(keys, ids)) as hub, \
            member("m2") as m2, member("m2") as m2_asks, member("m3") as m3:
        serve(hub, keys.resume_all, b"the coordinator")
        serve(m3, keys.status("m3"), b"m3 itself")
        serve(m2, keys.resume("m3"), b"m2 as the coordinator")
        serve(m2, keys.status("m3"), b"m2 as m3")
        deadline = time.monotonic() + 20.0
        resumed: list[bytes] = []
        status: list[bytes] = []
        while not (resumed and status):  # until the honest answers come: the paths are open
            assert time.monotonic() < deadline, (resumed, status)
            resumed, status = answers(m3, keys.resume("m3")), answers(hub, keys.status("m3"))
        for _ in range(3):  # and a few rounds more, once the forgers had time to be heard
            assert answers(m3, keys.resume("m3")) == [b"the coordinator"]
            assert answers(hub, keys.status("m3")) == [b"m3 itself"]
            assert answers(m2_asks, keys.resume("m3")) == []
            assert answers(m2_asks, keys.status("m3")) == []


def test_a_module_serves_its_own_last_motions_to_the_others_and_no_one_serves_its(tmp_path):
    """A restarted follower asks its leader for its last motions (``module/<id>/history``):
    with the swarm's access control, m3 gets m2's own answer, and never the one m1 serves on
    m2's key."""
    ids = ["m1", "m2", "m3"]
    keys = KeySpace("s")
    z, member = acl_bus(tmp_path, ids)
    with open_session(z, hub=True, acl=acl_config(keys, ids)), \
            member("m1") as m1, member("m2") as m2, member("m3") as m3:
        serve(m2, keys.history("m2"), b"m2's motions")
        serve(m1, keys.history("m2"), b"m1 as m2")
        deadline = time.monotonic() + 20.0
        while not answers(m3, keys.history("m2")):  # until the path is open
            assert time.monotonic() < deadline, "m2's history never answered"
        for _ in range(3):
            assert answers(m3, keys.history("m2")) == [b"m2's motions"]


def make_certificates(folder: Path) -> tuple[Path, Path, Path]:
    """A throw-away CA and a hub certificate for 127.0.0.1 and localhost (openssl), as the
    README's TLS example makes them."""
    import shutil
    import subprocess

    if shutil.which("openssl") is None:
        pytest.skip("openssl is needed to make test certificates")
    ca_key, ca, key, csr, cert = (folder / n for n in ("ca.key", "ca.pem", "hub.key", "hub.csr",
                                                        "hub.pem"))
    ext = folder / "ext.cnf"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n")
    for cmd in (
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", ca_key, "-out", ca,
         "-days", "1", "-subj", "/CN=artpark test CA"],
        ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", csr, "-subj",
         "/CN=localhost"],
        ["x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial", "-out",
         cert, "-days", "1", "-extfile", ext],
    ):
        subprocess.run(["openssl", *map(str, cmd)], check=True, capture_output=True, timeout=60)
    return ca, cert, key


def test_a_swarm_over_tls_on_loopback(tmp_path, swarm_run):  # noqa: F811
    import yaml

    ca, cert, key = make_certificates(tmp_path)
    cfg_path = write_config(tmp_path)
    cfg = yaml.safe_load(cfg_path.read_text())
    port = cfg["zenoh"]["listen"][0].rsplit(":", 1)[1]
    cfg["zenoh"] = {"listen": [f"tls/127.0.0.1:{port}"],
                    "tls": {"root_ca_certificate": ca.name, "listen_certificate": cert.name,
                            "listen_private_key": key.name}}
    cfg_path.write_text(yaml.safe_dump(cfg))
    code, summary, err = finish(swarm_run(cfg_path, tmp_path / "run"))
    assert code == 0, err
    assert summary["assembled"] and len(summary["chain"]) == 3
