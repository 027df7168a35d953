"""The exceptions of the spheretrack client: one hierarchy under :class:`SpheretrackError`, each
message saying what to do."""

from __future__ import annotations

from typing import Any


class SpheretrackError(Exception):
    """Anything that went wrong talking to a sim-server."""


class NotFound(SpheretrackError):
    """No server's services appeared before the connect timeout."""

    def __init__(self, instance: str, prefix: str, waited: float) -> None:
        self.instance = instance
        self.prefix = prefix
        self.waited = waited
        super().__init__(
            f"no sim-server serves instance `{instance}` (prefix {prefix}) after {waited:g} s: "
            f"is it running with the same --instance and --prefix?"
        )


class Incompatible(SpheretrackError):
    """The server speaks another protocol version (schema or protocol hash differ, or iceoryx2
    refused to open a service with this package's types). Not retried."""

    def __init__(
        self,
        server_hash: int | None,
        client_hash: int,
        server_schema: int | None,
        client_schema: int,
        detail: str | None = None,
    ) -> None:
        self.server_hash = server_hash
        self.client_hash = client_hash
        self.server_schema = server_schema
        self.client_schema = client_schema
        if detail is None:
            detail = (
                f"protocol {server_hash or 0:016x} (schema {server_schema}), this client "
                f"{client_hash:016x} (schema {client_schema})"
            )
        super().__init__(
            f"incompatible server: {detail}; use a spheretrack package that matches the server's "
            f"build (PROTOCOL.md, 'Current version')"
        )

    @classmethod
    def at_open(cls, service: str, variant: str) -> "Incompatible":
        """iceoryx2 refused to open ``service`` (``IncompatibleTypes``, …)."""
        from ._wire import PROTOCOL_HASH, SCHEMA

        return cls(
            None,
            PROTOCOL_HASH,
            None,
            SCHEMA,
            f"the {service} service exists but cannot be opened ({variant}): is the server a build "
            f"of another protocol version? this client is protocol {PROTOCOL_HASH:016x} (schema {SCHEMA})",
        )


class Full(SpheretrackError):
    """The server is running but admits no more clients of this kind."""

    def __init__(self, limit: str) -> None:
        self.limit = limit
        super().__init__(
            f"the server is running but already has {limit}: restart it with a larger "
            f"--max-subscribers (or stop a client)"
        )


class Refused(SpheretrackError):
    """The server refused a control request; ``message`` is its reason for people, ``code``
    (a :class:`~spheretrack.RefusalCode`, or ``None``) what kind of refusal, for programs."""

    def __init__(self, request: str, message: str, code: Any = None) -> None:
        self.request = request
        self.message = message
        self.code = code
        super().__init__(f"the server refused `{request}`: {message}")


class Timeout(SpheretrackError):
    """Nothing arrived before the deadline while the server's process is still alive: it is
    paused, finished, waiting for lockstep participants, or stalled."""

    def __init__(self, what: str, waited: float) -> None:
        self.what = what
        self.waited = waited
        super().__init__(
            f"no {what} from the server within {waited:g} s: it is paused, finished, waiting for "
            f"lockstep participants or stalled (`status()` says which)"
        )


class ServerLost(SpheretrackError):
    """The server stopped or died while connected."""

    def __init__(self, detail: str) -> None:
        self.detail = detail
        super().__init__(f"the server stopped, stalled or died: {detail}; restart it and connect again")


class Unreachable(ServerLost):
    """Nothing arrived before the deadline from a server reached through this host's
    ``sim-gateway``, which says which side went silent (itself, the gateway of the server's host
    or the link to it, or the server behind that gateway): ``why``."""

    def __init__(self, what: str, waited: float, why: str) -> None:
        self.what = what
        self.waited = waited
        self.why = why
        self.detail = why
        SpheretrackError.__init__(self, f"no {what} from the server within {waited:g} s: {why}")


class NotCarried(Timeout):
    """Whole snapshots of one stream did not come within the deadline, yet the server is there
    (a summary newer than the last snapshot read came when asked for, or, with none read, it
    answered ``status``): this host does not get the stream (a ``sim-gateway --stream light``
    leaves ``snapshot`` out) or the server does not publish it (``snapshot-thin`` before
    ``thin-every``). ``fix`` says which and what to use instead. A :class:`Timeout`, so code
    that handles timeouts still handles it."""

    def __init__(self, what: str, waited: float, step: int, fix: str) -> None:
        self.what = what
        self.waited = waited
        self.step = step
        self.fix = fix
        SpheretrackError.__init__(self, f"no {what} within {waited:g} s, yet the server is there (at step {step}): {fix}")


class Finished(ServerLost):
    """The server reached its ``--until`` and exited (``--exit-at-until``) after this client
    read the snapshot (or summary) of that step, or, reading ``snapshot-thin``, after the
    server's summaries showed the run finished: a normal end, not a fault. A
    :class:`ServerLost` (the server is gone), so code that handles that still handles it."""

    def __init__(self, step: int) -> None:
        self.step = step
        self.detail = f"it finished its run at step {step} and exited"
        SpheretrackError.__init__(self, f"the server finished its run at step {step} and exited")


class Evicted(SpheretrackError):
    """The server removed this client from lockstep (policy evict) because it missed its
    deadline; the server goes on without it."""

    def __init__(self, step: int, deadline_ms: int) -> None:
        self.step = step
        self.deadline_ms = deadline_ms
        super().__init__(
            f"evicted from lockstep at step {step}: missed the {deadline_ms} ms deadline (policy "
            f"evict); the server goes on without this client (join_lockstep again to go on)"
        )


class ReleasedError(SpheretrackError):
    """A snapshot view was used after its shared-memory sample was returned to the server."""

    def __init__(self, step: int) -> None:
        self.step = step
        super().__init__(
            f"the snapshot of step {step} was released (by release(), the end of its `with`, "
            f"the next snapshot() or close()): its shared memory may hold another step now; "
            f"call .copy() before releasing to keep the data"
        )


class IpcError(SpheretrackError):
    """An iceoryx2 failure that is none of the above."""


class ClosedError(SpheretrackError):
    """The client was used after :meth:`Client.close`."""

    def __init__(self) -> None:
        super().__init__("the client is closed; connect again")
