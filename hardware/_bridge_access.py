"""Who may connect to the bridge: the host it binds, the shared token, one connection."""

from __future__ import annotations

import hmac
import ipaddress
import socket
import threading
import time
from dataclasses import dataclass, field

from ._errors import HardwareValueError


def is_loopback(host: str) -> bool:
    """Whether `host` names only this machine (127.0.0.0/8, ::1 or "localhost")."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.split("%", 1)[0]).is_loopback
    except ValueError:
        return False


def check_host(host, *, token: str | None) -> str:
    """The host to bind, refused when empty, or not loopback while there is no token."""
    if not isinstance(host, str) or not host.strip():
        raise HardwareValueError(
            f"host must name an interface (e.g. 127.0.0.1), got {host!r}: an empty host "
            "would bind every interface"
        )
    if not is_loopback(host) and not token:
        raise HardwareValueError(
            f"host {host!r} is not loopback: serving beyond this machine needs a shared "
            "token (--token / --token-file / [hardware.labview] token)"
        )
    return host


def check_token(token) -> str | None:
    """A shared token: None, or a non-empty printable string without spaces."""
    if token is None:
        return None
    if not isinstance(token, str) or not token or not token.isprintable() or " " in token:
        raise HardwareValueError("token must be a non-empty printable string without spaces")
    return token


def token_matches(given, token: str) -> bool:
    """Whether a message's `"token"` is the shared token (compared in constant time)."""
    return isinstance(given, str) and hmac.compare_digest(
        given.encode("utf-8", "replace"), token.encode("utf-8")
    )


@dataclass(eq=False)
class Client:
    """One connection: its socket, peer, admission and authentication state."""

    conn: socket.socket
    peer: tuple
    since: float = field(default_factory=time.monotonic)
    pending: bool = True  # no complete message yet: may be evicted at the cap
    evicted: bool = False
    authenticated: bool = False
    send_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def host(self) -> str:
        return str(self.peer[0])

    @property
    def name(self) -> str:
        return f"{self.peer[0]}:{self.peer[1]}"
