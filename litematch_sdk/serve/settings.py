"""The limits and switches of one `litematch serve` instance, validated once."""
from __future__ import annotations

import ipaddress
from dataclasses import dataclass

from .security import allowed_hosts

MIB = 1024 * 1024


@dataclass(frozen=True)
class ServeSettings:
    """What the server admits and how long it waits.

    `workers` inference threads run at once and up to `queue` more requests wait; beyond that
    a request gets 503 with Retry-After. `max_body_bytes` caps a request body (413),
    `max_image_pixels` each uploaded image and `max_request_pixels` the two together (422, checked
    from the headers before decoding: what decoding and answering cost follows them) and
    `max_pixels` the network input after ``scale`` / ``max_side`` (422). `timeout_s` is the
    deadline of a whole request, upload included (408 while uploading, 504 after). A connection
    has `header_timeout_s` to send a complete request head (from its opening or its previous
    response), and at most `max_connections` are open: one more evicts the one waiting longest for
    its head, or gets 503 when all are busy (see serve.protocol). With
    `api_key` set, /v1/* and /metrics need ``Authorization: Bearer KEY`` or ``X-API-Key: KEY``.
    `allowed_hosts` are the Host names the server answers to (``*.example.com`` patterns and ``*``
    allowed); empty means the loopback names for a loopback bind, any host otherwise (`hosts`).
    """

    host: str = "127.0.0.1"
    port: int = 8000
    workers: int = 1
    queue: int = 4
    max_body_bytes: int = 32 * MIB
    max_image_pixels: int = 16_000_000
    max_request_pixels: int = 16_000_000
    max_pixels: int = 2_100_000
    timeout_s: float = 60.0
    header_timeout_s: float = 10.0
    max_connections: int = 256
    api_key: str | None = None
    allowed_hosts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in ("workers", "max_connections", "max_body_bytes", "max_image_pixels", "max_request_pixels",
                     "max_pixels"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.queue < 0:
            raise ValueError(f"queue must be 0 or more, got {self.queue}")
        if not 0 <= self.port <= 65535:
            raise ValueError(f"port must be in 0..65535, got {self.port}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {self.timeout_s}")
        if not 0 < self.header_timeout_s < float("inf"):
            raise ValueError(f"header_timeout_s must be positive and finite, got {self.header_timeout_s}")
        if self.api_key is not None and not (self.api_key.isascii() and self.api_key.isprintable()
                                             and self.api_key == self.api_key.strip()):
            raise ValueError("the API key must be printable ASCII without leading or trailing spaces: a client's "
                             "key arrives stripped and latin-1 decoded, so this one could never match; make one "
                             "with `python -c 'import secrets; print(secrets.token_urlsafe(32))'`")
        for pattern in self.allowed_hosts:
            if not pattern or "*" in pattern[1:] or (pattern.startswith("*") and pattern != "*"
                                                     and not pattern.startswith("*.")):
                raise ValueError(f"allowed host {pattern!r} is not a host name or pattern: give a name "
                                 "(example.com, 10.0.0.5), a domain wildcard (*.example.com) or * for any")
        if self.api_key is not None and len(self.api_key) < 16:
            raise ValueError("the API key must be at least 16 characters; make one with "
                             "`python -c 'import secrets; print(secrets.token_urlsafe(32))'`")

    @property
    def capacity(self) -> int:
        """Requests admitted at once: running plus waiting."""
        return self.workers + self.queue

    @property
    def hosts(self) -> tuple[str, ...]:
        """The Host names answered: `allowed_hosts`, else loopback names for a loopback bind, else any."""
        return allowed_hosts(self.host, self.loopback, self.allowed_hosts)

    @property
    def loopback(self) -> bool:
        """Whether `host` only accepts connections from this machine."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False
