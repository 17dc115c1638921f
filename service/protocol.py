"""uvicorn's HTTP/1.1 protocol (h11) with the service's guards on every connection, below the app:

- its own parse errors answered like every other error of the service: a JSON body
  ``{"error": "invalid_request", "detail": ...}`` instead of plain text (a bad Content-Length, a
  malformed request line or header never reaches the app);
- a cap on open connections (``max_connections``): past it the connection idle longest (no
  request in progress, or a request head still arriving, and no bytes waiting unread; those that
  never had a request answered go first) is closed to make room; with none idle, the slowest
  one goes: an answer the client is not reading (longest blocked first), then the body that has
  been arriving longest (answered 503 ``too_many_connections``). Only when every connection is
  busy with a request the app works on is the new one refused with 503 ``too_many_connections``
  and closed, so uploads that trickle in or answers left unread never lock robots out;
- a send deadline (``send_timeout_s``): an answer whose bytes the client does not take (the
  transport's buffer above its high-water mark, or bytes still buffered when the connection is
  closed) for that long is dropped and the connection aborted, so it leaves the cap's count;
- timeouts by phase: ``idle_timeout_s`` with no request in progress (before the first request and
  between keep-alive requests), ``header_timeout_s`` for a request's line and headers from their
  first byte (slowloris), ``body_timeout_s`` for its body after the headers (a stalled or
  unterminated upload). A late head or body is answered 408 ``request_timeout`` with
  ``Connection: close``, its buffered bytes dropped, and the connection closed; the app sees the
  client gone.

uvicorn has no header or body timeout of its own, hence this subclass; its keep-alive timeout is
set to the same ``idle_timeout_s``. Closed connections are summed up in one log line at most every
10 seconds, never one line per connection; so are accepts that failed for want of descriptors
(``quiet_accept_errors``: one line, no traceback). The connection a request arrived on is in the
context variable ``CONNECTION`` for the app (the bodies' budget closes the slowest body with it).

Descriptors: ``serve`` raises the soft open-files limit to the hard one; the cap and the listen
backlog (which is also how many connections one accept burst opens) are then sized so that the
cap, two bursts and ``RESERVED_FILES`` fit in it (``plan_descriptors``), lowering the backlog
first and the cap only when even a small backlog does not fit, with a warning.
"""

from __future__ import annotations

import contextvars
import json
import logging
import resource
import select
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

log = logging.getLogger("scenepolicy.service")

RESERVED_FILES = 64  # descriptors kept for everything but client connections: Redis, the bundle, logs
ACCEPT_BURST = 2048  # uvicorn's default listen backlog: how many connections one accept burst can open at once
MIN_BACKLOG = 128
BURSTS = 2  # accept bursts that can run before the connections of the first are counted (and evicted)
EVICTABLE = ("idle", "head")
CONNECTION: contextvars.ContextVar["JsonErrorH11Protocol | None"] = contextvars.ContextVar("scenepolicy_connection",
                                                                                         default=None)
DEADLINES = {"idle": "idle_timeout_s", "head": "header_timeout_s", "body": "body_timeout_s"}


@dataclass(frozen=True)
class ConnectionLimits:
    max_connections: int = 1000
    idle_timeout_s: float = 5.0
    header_timeout_s: float = 10.0
    body_timeout_s: float = 30.0
    send_timeout_s: float = 10.0
    backlog: int = ACCEPT_BURST

    @classmethod
    def of(cls, settings) -> "ConnectionLimits":
        cap, backlog = plan_descriptors(settings.max_connections)
        return cls(cap, settings.idle_timeout_s, settings.header_timeout_s, settings.body_timeout_s,
                   settings.send_timeout_s, backlog)


_limits: ConnectionLimits | None = None


def configure(settings) -> ConnectionLimits:
    """The limits of this process's connections, from the settings (``scenepolicy serve`` calls it)."""
    global _limits
    _limits = ConnectionLimits.of(settings)
    return _limits


def current_limits() -> ConnectionLimits:
    if _limits is None:  # a worker process of --workers N: the settings are in its environment
        from scenepolicy.service.settings import Settings

        return configure(Settings())
    return _limits


def raise_open_files_limit() -> int:
    """Raises this process's soft limit of open files to its hard limit; returns the soft limit now."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard == resource.RLIM_INFINITY or hard > soft:
        target = hard if hard != resource.RLIM_INFINITY else max(soft, 1 << 20)
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (target, hard))
            soft = target
        except (ValueError, OSError):
            pass
    return soft


def plan_descriptors(wanted: int, soft: int | None = None) -> tuple[int, int]:
    """(connection cap, listen backlog) that fit the open-files limit: the cap, ``BURSTS`` accept
    bursts of the backlog and ``RESERVED_FILES``. The backlog is lowered first (to no less than
    ``MIN_BACKLOG``), then the cap, with a warning."""
    if soft is None:
        soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    if soft == resource.RLIM_INFINITY:
        return wanted, ACCEPT_BURST
    backlog = max(MIN_BACKLOG, min(ACCEPT_BURST, (soft - RESERVED_FILES - wanted) // BURSTS))
    room = soft - RESERVED_FILES - BURSTS * backlog
    if room < wanted:
        log.warning("max_connections %d lowered to %d: the open-files limit is %d (raise ulimit -n)", wanted,
                    max(1, room), soft)
        return max(1, room), backlog
    return wanted, backlog


def effective_connection_cap(wanted: int) -> int:
    """``wanted``, lowered where the open-files limit could not hold it plus the accept bursts."""
    return plan_descriptors(wanted)[0]


class _AcceptErrors:
    """The event loop's handler for errors of its own: an accept that failed for want of
    descriptors (asyncio pauses accepting for a second, then goes on) is counted and summed up in
    one line at most every 10 s, without a traceback; anything else goes to the default handler."""

    def __init__(self, period_s: float = 10.0):
        self.period_s, self.count, self.last = period_s, 0, 0.0

    def __call__(self, loop, context) -> None:
        message = str(context.get("message", ""))
        if message.startswith("socket.accept() out of system resource"):
            self.count += 1
            now = time.monotonic()
            if now - self.last >= self.period_s:
                exc = context.get("exception")
                log.warning("accepting connections paused %d time(s) in the last %.0f s: out of descriptors (errno %s; "
                            "raise ulimit -n or lower max_connections)", self.count, now - self.last if self.last else 0.0,
                            getattr(exc, "errno", "?"))
                self.count, self.last = 0, now
            return
        loop.default_exception_handler(context)


def quiet_accept_errors(loop) -> None:
    """Installs ``_AcceptErrors`` on the loop (the app's start-up does)."""
    loop.set_exception_handler(_AcceptErrors())


class _Closings:
    """Counts connections closed by the guards; logs the sums at most every 10 s."""

    def __init__(self, period_s: float = 10.0):
        self.period_s = period_s
        self.counts: Counter[str] = Counter()
        self.totals: Counter[str] = Counter()  # since the process started: the metrics' counter
        self.last = time.monotonic()

    def add(self, why: str) -> None:
        self.counts[why] += 1
        self.totals[why] += 1
        now = time.monotonic()
        if now - self.last >= self.period_s:
            log.warning("connections closed in the last %.0f s: %s", now - self.last,
                        ", ".join(f"{n} {why}" for why, n in sorted(self.counts.items())))
            self.counts.clear()
            self.last = now


CLOSINGS = _Closings()


def _raw_answer(status: int, reason: str, code: str, detail: str, extra: tuple[tuple[str, str], ...] = ()) -> bytes:
    """A whole JSON answer as bytes, for a connection whose request never reached h11's request state."""
    body = json.dumps({"error": code, "detail": detail}).encode()
    head = [f"HTTP/1.1 {status} {reason}", "content-type: application/json", f"content-length: {len(body)}",
            "connection: close", *(f"{k}: {v}" for k, v in extra)]
    return ("\r\n".join(head) + "\r\n\r\n").encode() + body


class JsonErrorH11Protocol(H11Protocol):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.limits = current_limits()
        self.timeout_keep_alive = self.limits.idle_timeout_s
        self.phase: str | None = None
        self.served = False  # a request of this connection was answered
        self._timer = None
        self._send_timer = None  # the send deadline while the client does not take the answer
        self._lost = False

    # ---- the guards --------------------------------------------------------------------------------
    def _tables(self) -> tuple[OrderedDict, OrderedDict, OrderedDict, OrderedDict]:
        """This server's connections that may be closed to make room, in the order they go: those
        that never completed a request, kept-alive ones that did (a robot between two nodes), answers
        the client does not read (blocked longest first), bodies arriving (longest first)."""
        tables = getattr(self.server_state, "scenepolicy_evictable", None)
        if tables is None:
            tables = self.server_state.scenepolicy_evictable = (OrderedDict(), OrderedDict(), OrderedDict(), OrderedDict())
        return tables

    def _evictable(self):
        fresh, used, _, _ = self._tables()
        yield from fresh
        yield from used

    def _slow(self):
        _, _, blocked, bodies = self._tables()
        yield from blocked
        yield from bodies

    def _enter(self, phase: str | None) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.phase = phase
        fresh, used, _, bodies = self._tables()
        fresh.pop(self, None)
        used.pop(self, None)
        bodies.pop(self, None)
        if phase in EVICTABLE:
            (used if self.served else fresh)[self] = None
        elif phase == "body":
            bodies[self] = None
        if phase in DEADLINES:
            self._timer = self.loop.call_later(getattr(self.limits, DEADLINES[phase]), self._expired)

    def _sync(self) -> None:
        """The phase h11's state says the connection is in (timers restart only on a change)."""
        their = self.conn.their_state
        if their is h11.SEND_BODY:
            phase = "body"
        elif their is h11.IDLE:
            phase = "head" if self.phase == "head" or self.conn.trailing_data[0] else "idle"
            if self.cycle is not None and not self.cycle.response_complete:
                phase = "app"
        else:
            phase = "app"  # the app works, or uvicorn is closing the connection
        if phase != self.phase:
            self._enter(phase)

    def _close(self, why: str, answer: bytes = b"") -> None:
        self._enter(None)
        if self.transport.is_closing():
            return
        CLOSINGS.add(why)
        if answer:
            self.transport.write(answer)
        self.transport.close()
        self._drain_or_abort()

    def _drain_or_abort(self) -> None:
        """A closed connection whose buffered answer the client does not take within the send
        timeout is aborted (a plain close waits for the buffer to drain, holding the descriptor)."""
        if not self._lost and self.transport.get_write_buffer_size() > 0 and self._send_timer is None:
            self._send_timer = self.loop.call_later(self.limits.send_timeout_s, self._send_expired)

    def _send_expired(self) -> None:
        self._send_timer = None
        if self._lost:
            return
        CLOSINGS.add("send timeout")
        self._abort()

    def _abort(self) -> None:
        self._enter(None)
        self._tables()[2].pop(self, None)
        cycle = self.cycle
        if cycle is not None and not cycle.response_complete:
            cycle.disconnected = True
            cycle.message_event.set()
        self.transport.abort()

    def _end_body(self, status: int, reason: bytes, code: str, detail: str, why: str,
                  extra: tuple[tuple[bytes, bytes], ...] = ()) -> None:
        """Answers a request whose body is still arriving (if its answer has not started) and closes:
        the app's reads end (the client is gone to it) and its own answer goes nowhere."""
        cycle = self.cycle
        answer = b""
        if cycle is not None and not cycle.response_started:
            body = json.dumps({"error": code, "detail": detail}).encode()
            headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                       (b"connection", b"close"), *extra]
            try:
                answer = (self.conn.send(h11.Response(status_code=status, headers=headers, reason=reason))
                          + self.conn.send(h11.Data(data=body)) + self.conn.send(h11.EndOfMessage()))
            except h11.LocalProtocolError:
                answer = b""
        if cycle is not None:
            cycle.response_started = cycle.response_complete = True
            cycle.disconnected = True
            cycle.body = bytearray()
            cycle.message_event.set()
        self._close(why, answer)

    def end_slow_body(self, code: str, detail: str, why: str, retry_after_s: int = 1) -> bool:
        """Closes this connection if its request's body is still arriving (the bodies' budget and the
        connection cap make room with it); whether it did."""
        if self.phase != "body" or self.transport.is_closing():
            return False
        self._end_body(503, b"Service Unavailable", code, detail, why, ((b"retry-after", str(retry_after_s).encode()),))
        return True

    def _expired(self) -> None:
        self._timer = None
        phase = self.phase
        if phase == "idle":
            return self._close("idle")
        if phase == "head":
            s = self.limits.header_timeout_s
            return self._close("header timeout", _raw_answer(408, "Request Timeout", "request_timeout",
                                                            f"the request's headers did not arrive within {s:g} s"))
        s = self.limits.body_timeout_s
        self._end_body(408, b"Request Timeout", "request_timeout", f"the request's body did not arrive within {s:g} s",
                       "body timeout")

    # ---- uvicorn's protocol --------------------------------------------------------------------------
    def _silent(self) -> bool:
        """Whether no bytes wait unread on the socket. A connection accepted in a burst of an idle flood
        has its request waiting before the loop reads it: it is not idle, and is not closed for room."""
        sock = self.transport.get_extra_info("socket")
        if sock is None:
            return True
        poller = select.poll()
        poller.register(sock.fileno(), select.POLLIN)
        return not poller.poll(0)

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        self._enter("idle")
        if len(self.connections) <= self.limits.max_connections:
            return
        oldest = next((c for c in self._evictable() if c is not self and c._silent()), None)
        if oldest is not None:
            oldest._close("idle, over the connection cap")
            return
        slow = next((c for c in self._slow() if c is not self), None)
        if slow is not None:
            if slow.phase == "body":
                slow.end_slow_body("too_many_connections", "closed to make room for another connection: this request's "
                                   "body was the slowest to arrive; retry", "slowest body, over the connection cap")
            else:
                CLOSINGS.add("answer not read, over the connection cap")
                slow._abort()
            return
        self._close("refused, over the connection cap", _raw_answer(
            503, "Service Unavailable", "too_many_connections",
            f"{self.limits.max_connections} connections are busy with requests; retry", (("retry-after", "1"),)))

    def handle_events(self) -> None:
        token = CONNECTION.set(self)  # the app's task, created in here, copies this context
        try:
            super().handle_events()
        finally:
            CONNECTION.reset(token)

    def data_received(self, data: bytes) -> None:
        if self.phase == "idle":
            self._enter("head")
        super().data_received(data)
        if not self.transport.is_closing():
            self._sync()

    def on_response_complete(self) -> None:
        self.served = True
        super().on_response_complete()
        if self.transport.is_closing():
            self._enter(None)
            self._drain_or_abort()
        else:
            self._sync()

    def pause_writing(self) -> None:
        super().pause_writing()
        self._tables()[2][self] = None
        if self._send_timer is None:
            self._send_timer = self.loop.call_later(self.limits.send_timeout_s, self._send_expired)

    def resume_writing(self) -> None:
        super().resume_writing()
        self._tables()[2].pop(self, None)
        if self._send_timer is not None and not self.transport.is_closing():
            self._send_timer.cancel()
            self._send_timer = None

    def connection_lost(self, exc) -> None:
        self._lost = True
        self._enter(None)
        self._tables()[2].pop(self, None)
        if self._send_timer is not None:
            self._send_timer.cancel()
            self._send_timer = None
        super().connection_lost(exc)

    def send_400_response(self, msg: str) -> None:
        body = json.dumps({"error": "invalid_request", "detail": f"malformed HTTP request ({msg.rstrip('.')})"}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                   (b"connection", b"close")]
        try:
            self.transport.write(self.conn.send(h11.Response(status_code=400, headers=headers, reason=b"Bad Request")))
            self.transport.write(self.conn.send(h11.Data(data=body)))
            self.transport.write(self.conn.send(h11.EndOfMessage()))
        except h11.LocalProtocolError:  # the connection's state does not allow an answer any more
            pass
        self.transport.close()
        self._drain_or_abort()
