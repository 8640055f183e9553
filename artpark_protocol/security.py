"""Who may be on a swarm's bus and what each may do: credentials and the hub's access control.

Every process of a run has its own user and password (zenoh's user-password authentication):
``up`` makes them (:func:`new_credentials`), keeps them in the run folder with mode 0600
(:func:`write_credentials`; the hub gets the dictionary of all of them,
:func:`write_dictionary`) and hands each child the path of its own file in its launch file —
never on a command line or in a log. The hub refuses any session without valid credentials.

The hub's access-control list (:func:`acl_config`, zenoh's ``access_control``) allows each role
exactly what it needs, everything else is denied:

==============  =========================================  =================================
role (user)     may publish (put) / declare a token        may subscribe to / receive
==============  =========================================  =================================
module ``X``    ``module/X/**`` / ``alive/X``               ``clock`` (which carries the
                                                            others' states),
                                                            ``module/*/motion`` (a
                                                            driving chain's),
                                                            ``coordinator/**``,
                                                            ``alive/*`` (who is there)
                query ``coordinator/resume/X`` and          queries on ``module/X/status``
                ``module/*/history`` (its leader's last     and ``module/X/history``
                motions, once restarted);
                serve ``module/X/status`` and
                ``module/X/history``
``recorder``    ``recorder/progress`` / ``alive/recorder``  the whole swarm
``launcher``    nothing / ``alive/launcher``                the whole swarm
coordinator     the hub itself: ``clock``, ``coordinator/**``, ``alive/coordinator``
==============  =========================================  =================================

What is not protected: the traffic itself is not encrypted unless the endpoints use TLS
(``zenoh.tls``); anyone who can read the run folder has every credential; the hub's own process
is trusted.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from artpark_protocol.errors import UserError
from artpark_protocol.ids import LAUNCHER, RECORDER, check_id
from artpark_protocol.keys import KeySpace

SECRET_MODE = 0o600
"""Files holding passwords: read and write by their owner only."""


@dataclass(frozen=True)
class Credentials:
    """One process's user (its member id) and password."""

    user: str
    password: str


def new_credentials(user: str) -> Credentials:
    """Fresh credentials for member ``user``: a random 128-bit password."""
    return Credentials(check_id(user, "user"), secrets.token_urlsafe(16))


def _write_secret(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, SECRET_MODE)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, SECRET_MODE)  # also when the file was there before


def write_credentials(path: Path, cred: Credentials) -> None:
    """``{"user": ..., "password": ...}`` in ``path``, mode 0600."""
    _write_secret(path, json.dumps({"user": cred.user, "password": cred.password}) + "\n")


def read_credentials(path: Path) -> Credentials:
    """The credentials in ``path``; a one-line UserError naming the file otherwise."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        cred = Credentials(check_id(str(data["user"]), "user"), str(data["password"]))
    except OSError as exc:
        raise UserError(f"{path}: cannot read credentials: {exc.strerror or exc}") from None
    except (ValueError, KeyError, TypeError):
        raise UserError(f"{path}: not a credentials file (JSON with user and password)") from None
    if not cred.password:
        raise UserError(f"{path}: empty password")
    return cred


def write_dictionary(path: Path, creds: list[Credentials]) -> None:
    """The hub's dictionary of every member's ``user:password``, mode 0600."""
    _write_secret(path, "".join(f"{c.user}:{c.password}\n" for c in creds))


def _rule(rule_id: str, keys: list[str], messages: list[str], flow: str) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": keys}


READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
"""What a session sends to subscribe (ingress)."""
DELIVER_MESSAGES = ["put", "delete", "liveliness_token", "reply"]
"""What the hub sends a subscriber (egress)."""
INTEREST_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "declare_queryable"]
"""What the hub tells every member of the others' subscriptions (egress): a publisher that
hears of no subscriber sends nothing (zenoh's write-side filtering), so without these no put
would leave a member at all."""


def acl_config(keys: KeySpace, modules: list[str]) -> dict[str, Any]:
    """zenoh's ``access_control`` section for swarm ``keys.swarm`` with these modules (the table
    of the module docstring); default deny."""
    module_reads = [keys.clock, keys.coordinator_all, keys.alive_all, keys.motions,
                    keys.histories]
    rules = [
        _rule("read-all", [keys.all], READ_MESSAGES, "ingress"),
        _rule("deliver-all", [keys.all], DELIVER_MESSAGES, "egress"),
        _rule("read-module", module_reads, READ_MESSAGES, "ingress"),
        _rule("deliver-module", module_reads, DELIVER_MESSAGES, "egress"),
        _rule("token-recorder", [keys.alive(RECORDER)], ["liveliness_token"], "ingress"),
        _rule("progress-recorder", [keys.progress], ["put"], "ingress"),
        _rule("token-launcher", [keys.alive(LAUNCHER)], ["liveliness_token"], "ingress"),
        # a restarted follower asks its leader for the motions it missed
        _rule("ask-history", [keys.histories], ["query"], "ingress"),
        _rule("interest", [keys.all], INTEREST_MESSAGES, "egress"),
    ]
    subjects = [{"id": "observers", "usernames": [RECORDER, LAUNCHER]},
                {"id": "recorder", "usernames": [RECORDER]},
                {"id": "launcher", "usernames": [LAUNCHER]},
                {"id": "everyone", "usernames": [RECORDER, LAUNCHER, *modules]}]
    policies = [{"rules": ["read-all", "deliver-all"], "subjects": ["observers"]},
                {"rules": ["token-recorder", "progress-recorder"], "subjects": ["recorder"]},
                {"rules": ["token-launcher"], "subjects": ["launcher"]},
                {"rules": ["interest"], "subjects": ["everyone"]}]
    for m in modules:
        rules.append(_rule(f"publish-{m}", [f"{keys.root}/module/{check_id(m, 'module')}/**"],
                           ["put"], "ingress"))
        rules.append(_rule(f"token-{m}", [keys.alive(m)], ["liveliness_token"], "ingress"))
        # resuming: a restarted module asks the coordinator for its own last state; a
        # restarted coordinator asks each module for its status (the module's queryable)
        rules.append(_rule(f"ask-{m}", [keys.resume(m)], ["query"], "ingress"))
        rules.append(_rule(f"serve-{m}", [keys.status(m)], ["declare_queryable", "reply"],
                           "ingress"))
        rules.append(_rule(f"asked-{m}", [keys.status(m), keys.history(m)], ["query"],
                           "egress"))
        rules.append(_rule(f"serve-history-{m}", [keys.history(m)],
                           ["declare_queryable", "reply"], "ingress"))
        subjects.append({"id": f"module-{m}", "usernames": [m]})
        policies.append({"rules": ["read-module", "deliver-module", f"publish-{m}", f"token-{m}",
                                   f"ask-{m}", f"serve-{m}", f"asked-{m}", "ask-history",
                                   f"serve-history-{m}"],
                         "subjects": [f"module-{m}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}
