"""Network addresses: what a cotrans listener may bind, and the host of a Zenoh endpoint.

No cotrans listener binds every interface (0.0.0.0, ::): the bridge's settings
(:mod:`bridge.site_config`), the emulator's, the router's and the command line's bind flags are all
checked here before a socket is opened, and the doctor reads Zenoh endpoints with
:func:`endpoint_host`. Names are never resolved here: a host name passes as a name.
"""

from __future__ import annotations

import ipaddress
from typing import TYPE_CHECKING

from contract.errors import ConfigError

if TYPE_CHECKING:
    from contract.zenoh_io import ZenohConfig

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address


def ip_of(host: str) -> IPAddress | None:
    """``host`` as an IP address (IPv6 with or without brackets), or None for a name."""
    try:
        return ipaddress.ip_address(host.strip().strip("[]"))
    except ValueError:
        return None


def is_wildcard(host: str) -> bool:
    """Whether binding ``host`` listens on every interface (0.0.0.0, ::, ``*``, ``0``); no cotrans
    listener may (every listener binds configured interfaces only)."""
    ip = ip_of(host)
    return host.strip() in ("*", "0") or (ip is not None and ip.is_unspecified)


def loopback_cannot_reach(bind_host: str, peer_host: str) -> bool:
    """Whether a socket bound to ``bind_host`` cannot reach ``peer_host``: the bind address is
    loopback and the peer's is not (False when either is a name or empty)."""
    bind, peer = ip_of(bind_host), ip_of(peer_host)
    return bind is not None and peer is not None and bind.is_loopback and not peer.is_loopback


def check_bind_host(name: str, host: str, *, empty_means: str | None = None) -> None:
    """Refuse a bind address that would listen on every interface, saying what to write instead.

    Args:
        name: the field, for the error (``bind_host``).
        host: the configured address.
        empty_means: what an empty value stands for in this field; None: empty is refused too
            (asyncio binds every interface for an empty host).

    Raises:
        ConfigError: ``host`` is a wildcard, or empty where that is not allowed.
    """
    instead = "name this machine's address on the network that must reach it (127.0.0.1, or e.g. 192.168.1.10 " \
              "on the robot network)"
    if empty_means is not None:
        instead += f", or leave it empty for {empty_means}"
    if not host.strip():
        if empty_means is None:
            raise ConfigError(name, f"is empty, which binds every interface; {instead}")
        return
    if is_wildcard(host):
        raise ConfigError(name, f"{host!r} binds every interface; {instead}")


def endpoint_host(endpoint: str) -> str | None:
    """The host of a Zenoh endpoint ``proto/host:port[#…]`` (IPv6 in brackets, kept), None when it
    has no port."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    if "/" not in locator:
        return None
    address = locator.split("/", 1)[1]
    if ":" not in address:
        return None
    return address.rsplit(":", 1)[0]


def check_zenoh_listeners(zenoh: ZenohConfig) -> None:
    """Refuse Zenoh listen settings that bind every interface.

    A peer or router with no listen endpoint (and no json5 file to supply one) gets zenoh's default,
    ``tcp/[::]:0`` or ``tcp/[::]:7447``: every interface. A client never listens.

    Raises:
        ConfigError: on field ``listen`` (relative to the zenoh section).
    """
    if zenoh.mode == "client":
        return
    if not zenoh.listen and not zenoh.config_file:
        raise ConfigError("listen", f"a {zenoh.mode} with no listen endpoint listens on every interface (zenoh's default "
                                    "tcp/[::]); list one, e.g. [\"tcp/127.0.0.1:7447\"], or use mode = \"client\"")
    for endpoint in zenoh.listen:
        host = endpoint_host(endpoint)
        if host is not None and is_wildcard(host):
            raise ConfigError("listen", f"{endpoint!r} listens on every interface; name the interface's address, "
                                        "e.g. tcp/127.0.0.1:7447 (use a router to reach other hosts)")
