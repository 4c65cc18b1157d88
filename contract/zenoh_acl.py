"""The secure profile's Zenoh ACL, generated per robot from the site's robot names (``cotrans acl``).

Every process of robot N connects to the router as ``<role>@N`` (``bridge@sawyer``,
``controller@sawyer``, ``emulator@sawyer``, ``operator@sawyer``), and each identity may put, serve,
ask and hold tokens only under ``cotrans/N/…``, with the role split of :data:`ROLE_RIGHTS`; the
readers (``monitor``, ``viewer``) and every identity subscribe to and receive the whole site,
``cotrans/**``. The rules are written out robot by robot, never with a ``*`` chunk in place of the
robot's name: zenoh matches a rule's key expressions by inclusion, so ``cotrans/*/cmd/**`` would let
robot A's controller command robot B. Under the default-deny the same inclusion keeps wildcards out:
a put on ``cotrans/**`` or ``**`` is inside no allow rule, so it is dropped.

:func:`router_config` is the router's json5 file (``deploy/zenoh/router-secure.json5`` is its output
for the default robot), :func:`client_config` a process's client file, :func:`credentials_template`
the lines of the router's credentials file, passwords to be changed.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Sequence

from contract.errors import ConfigError

DEFAULT_ROBOTS = ("sawyer",)
"""The robots of the shipped files (``robot_name``'s default)."""
ROLES = ("bridge", "controller", "emulator", "operator")
"""The per-robot identities, in the order the files list them."""
READERS = ("monitor", "viewer")
"""Site-wide identities that read only (every robot's keys)."""
ROUTER_USER = "router"
DEFAULT_DICTIONARY = "deploy/zenoh/credentials.txt"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"

ROBOT_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*\Z")
"""A robot name the generator accepts: one key chunk with no wildcard, ``$``, ``@`` (the identity's
separator) or ``:`` (the credentials file's)."""

EVERY_MESSAGE = ("put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
READ_MESSAGES = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Right:
    """One allow rule of one role, on keys relative to ``cotrans/<robot>/`` (ingress: from that
    identity into the router)."""

    name: str
    messages: tuple[str, ...]
    keys: tuple[str, ...]


ROLE_RIGHTS: dict[str, tuple[Right, ...]] = {
    "bridge": (
        Right("outputs", ("put", "delete"), ("ft/**", "robot/**", "bridge/**")),
        Right("serve_bias", ("declare_queryable", "reply"), ("ft/bias",)),
        Right("serve_reset", ("declare_queryable", "reply"), ("bridge/reset",)),
        Right("token", ("liveliness_token",), ("alive/bridge",)),
    ),
    "controller": (
        Right("outputs", ("put", "delete"), ("cmd/**", "controller/**")),
        Right("serve_reset", ("declare_queryable", "reply"), ("controller/reset",)),
        Right("token", ("liveliness_token",), ("alive/controller",)),
        Right("ask_bias", ("query",), ("ft/bias",)),
    ),
    "emulator": (
        Right("outputs", ("put", "delete"), ("emulator/**",)),
        Right("serve_faults", ("declare_queryable", "reply"), ("emulator/faults",)),
        Right("token", ("liveliness_token",), ("alive/emulator",)),
    ),
    "operator": (
        Right("ask", ("query",), ("ft/bias", "emulator/faults", "bridge/reset", "controller/reset")),
    ),
}
"""What each role of robot N may do under ``cotrans/N/``, and nothing more."""


def put_groups(role: str) -> tuple[str, ...]:
    """The first key chunks under ``cotrans/<robot>/`` that ``role`` may put on (``ft``, ``robot``, …)."""
    return tuple(k.split("/", 1)[0] for r in ROLE_RIGHTS[role] if "put" in r.messages for k in r.keys)


def identity(role: str, robot: str) -> str:
    """The user name of ``role`` of ``robot`` (``controller@sawyer``); a reader's is its role alone."""
    return role if role in READERS else f"{role}@{robot}"


def check_robots(robots: Sequence[str]) -> tuple[str, ...]:
    """The robot names, checked: at least one, each a plain key chunk, none twice.

    Raises:
        ConfigError: on field ``robot``, naming the bad name and what a name may hold.
    """
    names = tuple(robots)
    if not names:
        raise ConfigError("robot", "name at least one robot (--robot NAME, the robot_name of its site.toml)")
    for name in names:
        if not ROBOT_NAME.match(name):
            raise ConfigError("robot", f"{name!r} is not a robot name: use letters, digits, '_', '.' and '-' "
                                       "(one key chunk of cotrans/<robot>/…, no '*', '$', '@', ':' or '/')")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError("robot", f"{', '.join(twice)} named more than once")
    return names


def _strings(values: Sequence[str]) -> str:
    return "[" + ", ".join(json.dumps(v) for v in values) + "]"


def _rule(rule_id: str, flows: Sequence[str], messages: Sequence[str], keys: Sequence[str]) -> str:
    return (f'      {{ id: {json.dumps(rule_id)}, permission: "allow", flows: {_strings(flows)},\n'
            f"        messages: {_strings(messages)},\n"
            f"        key_exprs: {_strings(keys)} }},")


def _header(robots: tuple[str, ...]) -> list[str]:
    args = " ".join(f"--robot {r}" for r in robots)
    example = identity("controller", robots[0])
    return [
        "// A cotrans site's Zenoh router with user/password authentication and a per-robot allow-list ACL.",
        f"// GENERATED by `cotrans acl {args}` (contract/zenoh_acl.py): do not edit the rules by hand; for",
        "// several robots behind one router, `cotrans acl --robot a --robot b > router-secure.json5`.",
        "// Run it with:  cotrans router --config deploy/zenoh/router-secure.json5",
        "// Every process then connects as a client with its own credentials (`cotrans acl --robot N --client ROLE`",
        "// writes its client file; `cotrans acl … --credentials` the credentials file's lines); the router is the",
        "// only process that listens.",
        "//",
        f"// Identities: <role>@<robot> (e.g. {example}) for the bridge, the controller, the emulator and the",
        "// operator of each robot; monitor and viewer read the whole site. An identity of robot N may put, serve,",
        "// ask and hold tokens only under cotrans/N/…: robot A's controller cannot command, bias, reset or forge",
        "// anything of robot B.",
        "//",
        "// Why default-deny and no cotrans/*/… in a rule: zenoh 1.10 matches a rule's key expressions by",
        "// INCLUSION (the message's key must be inside the rule's). A rule on cotrans/*/cmd/** includes every",
        "// robot's commands, and a deny rule on it does not catch a put on cotrans/** or **, which still reach",
        "// the bridge's command subscriber; the same holds for wildcard queries, liveliness tokens and queryables",
        "// (tests/system/test_zenoh_acl.py shows it). Under default-deny the same inclusion works for us: a wildcard is",
        "// inside no allow rule, so it is dropped.",
        "//",
        "// Who may do what (ingress = from that client into the router; egress = from the router to a client),",
        "// the keys under cotrans/<its robot>/:",
        "//   everyone      subscribe to and read liveliness under cotrans/** (every robot); receive whatever was",
        "//                 let in.",
        "//   bridge        put its outputs (ft/**, robot/**, bridge/**), serve ft/bias and bridge/reset, hold",
        "//                 alive/bridge.",
        "//   controller    put cmd/** and controller/**, serve controller/reset, ask ft/bias, hold",
        "//                 alive/controller.",
        "//   emulator      put emulator/**, serve emulator/faults, hold alive/emulator.",
        "//   operator      ask ft/bias, emulator/faults and the two resets (bias the sensor, inject faults in",
        "//                 emulation, clear a latched protective stop: `cotrans reset`).",
        "//   monitor, viewer  read only.",
        "// Why these:",
        "//   cmd/**              moves the robot.",
        "//   ft/wrench, robot/joint_states  the controller turns them into motion: forging them commands the robot.",
        "//   alive/controller    the bridge stops the robot when it disappears: forging it defeats that watchdog.",
        "//   ft/bias             any query on it re-zeroes the sensor: biased under a push, the controller then",
        "//                       moves the robot with nobody pushing. A queryable there could also fake the answer.",
        "//   bridge/reset, controller/reset  clear a protective stop: the robot may move again.",
        "//   emulator/faults     a query with a payload changes the emulated links. An ACL cannot tell a read (an",
        "//                       empty query) from a write, so monitors cannot read the fault report either; use",
        "//                       the operator identity for that.",
        "// A user in the credentials file but in no subject below can do nothing at all (it is not even let in to",
        "// subscribe). Keys outside cotrans/** are closed to everyone.",
        "// A second router (an office or monitoring host) runs this same file with its own clients and joins the",
        f"// site's router as an operator ({identity('operator', robots[0])}, its usrpwd user): the site router then lets in",
        "// at most what that robot's operator may do. Its own ACL must also let in what comes down from the site",
        "// router, which it cannot name by user: add a subject for its uplink interface (`interfaces: [\"eth1\"]`)",
        "// with a rule allowing put, delete, query, reply and the declarations on cotrans/** both ways, and have",
        "// its clients reach it on another interface (loopback): tests/system/test_robot_network_netns.py runs exactly that.",
    ]


def router_config(robots: Sequence[str] = DEFAULT_ROBOTS, dictionary_file: str = DEFAULT_DICTIONARY,
                  listen: str = DEFAULT_LISTEN) -> str:
    """The secure router's json5 file for ``robots``: usrpwd against ``dictionary_file``, listening on
    ``listen``, and the per-robot allow-list ACL.

    Raises:
        ConfigError: a bad or repeated robot name (:func:`check_robots`).
    """
    names = check_robots(robots)
    lines = _header(names) + [
        "{",
        '  mode: "router",',
        f"  listen: {{ endpoints: [{json.dumps(listen)}] }},     // the robot-network address in a real cell, never 0.0.0.0",
        "  scouting: { multicast: { enabled: false } },",
        "  transport: {",
        f'    auth: {{ usrpwd: {{ user: "{ROUTER_USER}", password: "change-me-{ROUTER_USER}", '
        f"dictionary_file: {json.dumps(dictionary_file)} }} }},",
        "  },",
        "  access_control: {",
        "    enabled: true,",
        '    default_permission: "deny",',
        "    rules: [",
        "      // Everyone on the site reads every robot.",
        _rule("read_the_site", ["ingress"], READ_MESSAGES, ["cotrans/**"]),
        _rule("deliver_within_the_site", ["egress"], EVERY_MESSAGE, ["cotrans/**"]),
    ]
    for robot in names:
        for role in ROLES:
            lines.append(f"\n      // The {role} of {robot}.")
            for right in ROLE_RIGHTS[role]:
                lines.append(_rule(f"{role}_{right.name}@{robot}", ["ingress"], right.messages,
                                   [f"cotrans/{robot}/{k}" for k in right.keys]))
    lines += ["    ],", "    subjects: ["]
    for robot in names:
        for role in ROLES:
            user = identity(role, robot)
            lines.append(f"      {{ id: {json.dumps(user)}, usernames: [{json.dumps(user)}] }},")
    lines.append(f'      {{ id: "readers", usernames: {_strings(READERS)} }},')
    lines += ["    ],", "    policies: ["]
    everyone = [identity(role, robot) for robot in names for role in ROLES] + ["readers"]
    lines.append(f'      {{ rules: ["read_the_site", "deliver_within_the_site"],\n        subjects: {_strings(everyone)} }},')
    for robot in names:
        for role in ROLES:
            rules = [f"{role}_{right.name}@{robot}" for right in ROLE_RIGHTS[role]]
            lines.append(f"      {{ rules: {_strings(rules)}, subjects: [{json.dumps(identity(role, robot))}] }},")
    lines += ["    ],", "  },", "}", ""]
    return "\n".join(lines)


def password_placeholder(user: str) -> str:
    """The template's password of ``user`` (``change-me-controller@sawyer``): to be changed on a site."""
    return f"change-me-{user}"


def credentials_template(robots: Sequence[str] = DEFAULT_ROBOTS) -> str:
    """The router's credentials file, one ``user:password`` line per identity, placeholder passwords."""
    users = [identity(role, robot) for robot in check_robots(robots) for role in ROLES] + list(READERS)
    return "".join(f"{u}:{password_placeholder(u)}\n" for u in users)


_CLIENT_USE = {
    "bridge": ["// Start it with",
               '//   cotrans daemon --config site.toml --set zenoh.config_file="{path}" --set zenoh.mode="client"'],
    "controller": ["// Start it with",
                   '//   cotrans controller --set zenoh.config_file="{path}" --set zenoh.mode="client"'],
    "emulator": ["// Start it with",
                 '//   cotrans emulate --set zenoh.config_file="{path}" --set zenoh.mode="client" --robot {robot} \\',
                 "//                   --connect tcp/127.0.0.1:7447",
                 "// It may publish …/emulator/**, serve …/emulator/faults and hold …/alive/emulator of its robot;",
                 "// only that robot's operator may query the faults (read or change them)."],
    "operator": ["// A person's tools at the robot: everything a monitor reads, plus the requests that change state",
                 "// without moving the robot directly (biasing the sensor, reading or changing the emulator's faults,",
                 "// resetting a latched stop), for this robot only. It cannot command the robot. From the shell:",
                 "//   cotrans reset --robot {robot} --zenoh-config {path} --mode client"],
}


def client_config(role: str, robot: str, connect: str = DEFAULT_LISTEN, path: str | None = None) -> str:
    """The client json5 file of ``role`` of ``robot``, connecting to ``connect``; ``path`` is where it
    will be kept, for the usage line (default ``deploy/zenoh/client-<role>.json5``).

    Raises:
        ConfigError: an unknown role or a bad robot name.
    """
    if role not in ROLES:
        raise ConfigError("client", f"{role!r} is not a role: one of {', '.join(ROLES)}")
    check_robots([robot])
    user = identity(role, robot)
    where = path or f"deploy/zenoh/client-{role}.json5"
    lines = [f"// The {role} of robot {robot} as a client of the secure router (router-secure.json5), as {user}.",
             f"// GENERATED by `cotrans acl --robot {robot} --client {role}` (contract/zenoh_acl.py)."]
    lines += [x.format(path=where, robot=robot) for x in _CLIENT_USE[role]]
    if role != "operator":
        lines += ["// zenoh.mode must be given too: the config's mode (peer by default) overrides the file's, and a peer",
                  "// would listen for direct connections that never pass the router's ACL."]
    lines += [
        "{",
        '  mode: "client",',
        f"  connect: {{ endpoints: [{json.dumps(connect)}] }},",
        "  scouting: { multicast: { enabled: false } },",
        f"  transport: {{ auth: {{ usrpwd: {{ user: {json.dumps(user)}, password: {json.dumps(password_placeholder(user))} }} }} }},",
        "}",
        "",
    ]
    return "\n".join(lines)
