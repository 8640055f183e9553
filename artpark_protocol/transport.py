"""Zenoh sessions for swarm processes: configuration, opening, joining.

Topology: the coordinator is the hub — a zenoh *router* listening on the config's
``zenoh.listen`` endpoints (loopback by default). Every other process opens in the config's
``zenoh.mode`` and connects to the hub (``zenoh.connect``, defaulting to the hub's listen
endpoints):

* ``client`` (default): no listener; the hub routes everything. The topology is complete the
  moment a process is connected, and the hub forwards each sender's messages in order, which
  the lockstep relies on (a follower has its leader's state of step k − 1 before Tick k).
* ``peer``: each process also listens on ``zenoh.peer_listen`` (an ephemeral loopback port) and
  gossip connects the peers directly to each other (the hub does not relay between peers).
  Faster, but a peer-to-peer link may still be forming when a run starts.

Multicast scouting is always off, so nothing is sent to any address but the endpoints. Every
session authenticates (:mod:`artpark_protocol.security`): a member with the user and password of
``zenoh.credentials``, the hub against ``zenoh.dictionary``, applying the access-control list it
is given. zenoh is imported inside the functions: the protocol's other parts work without it.
"""

from __future__ import annotations

import json
import logging
from typing import TYPE_CHECKING, Any

from artpark_protocol.security import read_credentials

if TYPE_CHECKING:
    import zenoh

    from artpark_protocol.config import ZenohSettings

CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 200, "period_increase_factor": 2}
"""How often a member tries the hub again while it cannot reach it — at its start, before the
hub listens, and after the hub is lost until a new one is up: every 50 ms at first, every 200 ms
at most. zenoh's default (1 s, doubling up to 4 s) left a member up to seconds behind a hub that
had come up (measured, a coordinator killed mid-run on ``configs/3mod.yaml``: the run resumed
3.04-3.07 s after the kill, 2.03-2.37 s with these)."""


def zenoh_config(
    zcfg: ZenohSettings, *, hub: bool = False, connect: list[str] | None = None,
    acl: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A zenoh Config for one swarm process (module docstring: the topology).

    ``hub=True``: the coordinator — mode router, listening on ``zcfg.listen``. Otherwise mode
    ``zcfg.mode`` (no listener in client mode; peers listen on ``zcfg.peer_listen``),
    connecting to ``connect`` or ``zcfg.connect`` or, when both are empty, ``zcfg.listen``.
    ``zcfg.json5`` (a native zenoh config file) is the base when given: a key it sets is
    kept; the keys it leaves unset get the values above. Multicast scouting is always off,
    whatever that file says: nothing is sent to a multicast address. Authentication: the hub
    checks every session against ``zcfg.dictionary`` and applies ``acl`` (zenoh's
    ``access_control`` section); a member presents ``zcfg.credentials``.
    """
    import zenoh

    base = zenoh.Config.from_file(str(zcfg.json5)) if zcfg.json5 else zenoh.Config()

    default = zenoh.Config()

    def unset(key: str) -> bool:
        # without a native file every key is ours; with one, only those it leaves at default
        return zcfg.json5 is None or base.get_json(key) == default.get_json(key)

    def put(key: str, value: Any) -> None:
        if unset(key):
            base.insert_json5(key, json.dumps(value))

    if zcfg.tls is not None:
        tls = zcfg.tls
        put("transport/link/tls/root_ca_certificate", str(tls.root_ca_certificate))
        if hub and tls.listen_certificate is not None:
            put("transport/link/tls/listen_certificate", str(tls.listen_certificate))
            put("transport/link/tls/listen_private_key", str(tls.listen_private_key))
    if hub:
        put("mode", "router")
        put("listen/endpoints", list(zcfg.listen))
        if zcfg.dictionary is not None:
            base.insert_json5("transport/auth/usrpwd",
                              json.dumps({"dictionary_file": str(zcfg.dictionary)}))
        if acl is not None:
            base.insert_json5("access_control", json.dumps(acl))
    else:
        if zcfg.credentials is not None:
            cred = read_credentials(zcfg.credentials)
            base.insert_json5("transport/auth/usrpwd",
                              json.dumps({"user": cred.user, "password": cred.password}))
        put("mode", zcfg.mode)
        # a client needs no listener; peers listen on an ephemeral loopback port so that
        # gossip can connect them to each other (the hub does not relay between peers)
        put("listen/endpoints", [] if zcfg.mode == "client" else list(zcfg.peer_listen))
        put("connect/endpoints", list(connect or zcfg.connect or zcfg.listen))
        put("connect/timeout_ms", int(zcfg.connect_timeout * 1000))
        put("connect/retry", CONNECT_RETRY)
        put("connect/exit_on_failure", True)
    base.insert_json5("scouting/multicast/enabled", "false")
    put("scouting/gossip/enabled", True)
    return base


def open_session(
    zcfg: ZenohSettings, *, hub: bool = False, connect: list[str] | None = None,
    acl: dict[str, Any] | None = None,
) -> zenoh.Session:
    """``zenoh.open(zenoh_config(...))``; use it as a context manager so it is always closed."""
    import zenoh

    return zenoh.open(zenoh_config(zcfg, hub=hub, connect=connect, acl=acl))


def join_swarm(
    zcfg: ZenohSettings, log: logging.Logger, connect: list[str] | None = None
) -> zenoh.Session | None:
    """A member's session (:func:`open_session`), or None after logging why the hub could not
    be reached (the caller exits with code 1)."""
    import zenoh

    try:
        return open_session(zcfg, connect=connect)
    except zenoh.ZError as exc:
        hint = "" if zcfg.credentials else " (no credentials given)"
        log.error("cannot join the swarm%s: %s", hint, exc)
        return None
