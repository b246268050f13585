"""Typed publish/subscribe, request/reply and actions over Zenoh.

This is the one place that turns messages into Zenoh traffic:

* :class:`TypedPublisher` encodes and puts, with the payload's Zenoh ``Encoding``
  (``application/msgpack;amber.<TypeName>``); :func:`publisher_for` and
  :func:`subscribe_topic` take an entry of the topic table (:mod:`amber.common.topics`).
* :func:`subscribe` decodes in the Zenoh callback and hands the message on; a
  malformed payload is logged and dropped, the subscriber keeps running.
* :class:`QueryServer` serves a queryable from its own worker thread (Zenoh
  callbacks must not block), decodes the request, runs the handler, and replies
  with the encoded result or an :class:`ErrorReply` carrying the error code.
* :func:`call` sends a query with ``ConsolidationMode.NONE`` and returns the typed
  reply, raising :class:`RemoteError` or :class:`ServiceUnavailable`.
* :class:`ActionServer` / :class:`ActionClient` implement actions (goal accepted or
  rejected at once with a goal id, feedback published, result fetchable by goal id,
  cancel as a query).
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, ClassVar, Generic, Literal, TypeVar

import msgspec
import zenoh

from amber.common.codec import decode, encode
from amber.common.errors import (
    AmberError,
    CodecError,
    ConfigError,
    RemoteError,
    ServiceUnavailable,
)
from amber.common.keys import ActionKeys
from amber.common.messages.actions import (
    ActionStatus,
    CancelRequest,
    GoalAccepted,
    ResultRequest,
)
from amber.common.messages.core import ErrorReply
from amber.common.topics import Topic, encoding_name, topic_at

log = logging.getLogger(__name__)

Req = TypeVar("Req", bound=msgspec.Struct)
Rep = TypeVar("Rep", bound=msgspec.Struct)
M = TypeVar("M", bound=msgspec.Struct)

ZENOH_TIMEOUT_REPLY = b"Timeout"
"""Payload of the error reply Zenoh itself delivers when a matched queryable does not
answer before the query's timeout (as opposed to an :class:`ErrorReply` from a service)."""

DEFAULT_TIMEOUT_S = 5.0
"""Default wall-clock timeout of a query, s (a query is a network round trip)."""


def _payload_bytes(payload: Any) -> bytes:
    return b"" if payload is None else bytes(payload.to_bytes())


def encoding_of(message_type: type[msgspec.Struct]) -> zenoh.Encoding:
    """The Zenoh encoding of ``message_type`` payloads: MessagePack plus the type name."""
    return zenoh.Encoding(encoding_name(message_type))


class TypedPublisher(Generic[M]):
    """A Zenoh publisher of one message type on one key."""

    def __init__(self, session: zenoh.Session, key: str, message_type: type[M]) -> None:
        check_topic_type(key, message_type)
        self.key = key
        self.message_type = message_type
        self.encoding = encoding_of(message_type)
        self._publisher = session.declare_publisher(key, encoding=self.encoding)
        self.count = 0

    def put(self, message: M) -> None:
        """Encode and publish ``message``."""
        if not isinstance(message, self.message_type):
            raise TypeError(
                f"{self.key} carries {self.message_type.__name__}, got {type(message).__name__}"
            )
        self._publisher.put(encode(message))
        self.count += 1


def check_topic_type(key: str, message_type: type[msgspec.Struct]) -> None:
    """Raise :class:`ConfigError` if ``key`` is a table topic of another message type.

    Every publisher and subscriber passes through here, so a node cannot drift from the
    topic table (:data:`amber.common.topics.TOPICS`).
    """
    table_topic = topic_at(key)
    if table_topic is not None and table_topic.type is not message_type:
        raise ConfigError(
            f"{key} carries {table_topic.type.__name__} (topic table), not {message_type.__name__}"
        )


def publisher_for(session: zenoh.Session, robot: str, topic: Topic) -> TypedPublisher[Any]:
    """A publisher of ``topic`` (an entry of :data:`amber.common.topics.TOPICS`)."""
    return TypedPublisher(session, topic.key(robot), topic.type)


class DecodeErrorCounter:
    """Counts and logs malformed payloads per key; thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.last_error = ""

    def record(self, key: str, error: Exception) -> None:
        """Log ``error`` for ``key`` and count it."""
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            self.last_error = f"{key}: {error}"
        log.warning("rejected malformed payload on %s: %s", key, error)


decode_errors = DecodeErrorCounter()
"""Process-wide counter of rejected payloads (reported in the service status)."""


def subscribe(
    session: zenoh.Session,
    key: str,
    message_type: type[M],
    handler: Callable[[M], None],
) -> Any:
    """Subscribe to ``key``; ``handler`` gets each valid decoded message.

    The handler runs on a Zenoh thread: it must be quick and must not call Zenoh.
    Malformed payloads are logged, counted in :data:`decode_errors` and dropped.
    """
    check_topic_type(key, message_type)

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            message = decode(_payload_bytes(sample.payload), message_type)
        except CodecError as exc:
            decode_errors.record(str(sample.key_expr), exc)
            return
        try:
            handler(message)
        except Exception:  # a handler bug must not kill the Zenoh thread
            log.exception("handler for %s failed", key)

    return session.declare_subscriber(key, on_sample)


def subscribe_topic(
    session: zenoh.Session, robot: str, topic: Topic, handler: Callable[[Any], None]
) -> Any:
    """:func:`subscribe` to ``topic`` of robot ``robot``, decoding its table type."""
    return subscribe(session, topic.key(robot), topic.type, handler)


class Latest(Generic[M]):
    """Keeps the most recent message of a subscription, with a condition to wait on."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self.message: M | None = None
        self.count = 0
        self.received_wall: float = 0.0

    def __call__(self, message: M) -> None:
        with self._cond:
            self.message = message
            self.count += 1
            self.received_wall = time.monotonic()
            self._cond.notify_all()

    def wait(self, predicate: Callable[[M], bool] | None = None, timeout: float = 10.0) -> M:
        """Block until a message (satisfying ``predicate``) arrives; wall-clock ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.message is not None and (predicate is None or predicate(self.message)):
                    return self.message
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise ServiceUnavailable("no matching message before timeout")
                self._cond.wait(remaining)

    def get(self) -> M | None:
        """The latest message or None."""
        with self._cond:
            return self.message


Handler = Callable[[Any], msgspec.Struct]


class QueryServer:
    """Serves one queryable key from a dedicated worker thread.

    The handler takes the decoded request and returns a reply message or raises
    :class:`AmberError` (its ``code`` goes on the wire). Any other exception becomes
    ``internal_error``; the server keeps serving either way.

    The worker blocks in Zenoh's ``recv`` with the GIL released; closing the session
    ends it. A node joins its servers' workers (:meth:`join_all`) after closing the
    session and before the interpreter finalises: a worker that returns from ``recv``
    while Python is finalising is ended by ``pthread_exit`` inside PyO3's frames, and
    the forced unwind caught there aborts the process ("FATAL: exception not
    rethrown", exit -6 on one SIGTERM of the clean-stop test in CI).
    """

    _live: ClassVar[weakref.WeakSet[QueryServer]] = weakref.WeakSet()

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        request_type: type[Any] | None,
        handler: Handler,
        *,
        name: str | None = None,
    ) -> None:
        self.key = key
        self.request_type = request_type
        self.handler = handler
        self.served = 0
        self.errors = 0
        self._queryable = session.declare_queryable(key)
        self._thread = threading.Thread(target=self._run, name=name or f"query:{key}", daemon=True)
        self._thread.start()
        QueryServer._live.add(self)

    @classmethod
    def join_all(cls, timeout: float) -> list[str]:
        """Wait up to ``timeout`` wall s in all for every server's worker to end (after
        the session was closed). Returns the keys of workers still running."""
        deadline = time.monotonic() + timeout
        for server in list(cls._live):
            server._thread.join(max(0.0, deadline - time.monotonic()))
        return [server.key for server in list(cls._live) if server._thread.is_alive()]

    def _run(self) -> None:
        while True:
            try:
                query = self._queryable.recv()
            except Exception:  # channel closed: the session is closing
                return
            try:
                with query:
                    self._serve(query)
            except Exception:
                log.exception("failed to reply on %s", self.key)

    def _serve(self, query: zenoh.Query) -> None:
        self.served += 1
        try:
            if self.request_type is None:
                request = None
            else:
                request = decode(_payload_bytes(query.payload), self.request_type)
            reply = self.handler(request)
            query.reply(self.key, encode(reply), encoding=encoding_of(type(reply)))
        except AmberError as exc:
            self.errors += 1
            if isinstance(exc, CodecError):
                decode_errors.record(self.key, exc)
            else:
                log.info("query on %s failed: %s: %s", self.key, exc.code, exc.message)
            query.reply_err(
                encode(ErrorReply(code=exc.code, message=exc.message)),
                encoding=encoding_of(ErrorReply),
            )
        except Exception as exc:
            self.errors += 1
            log.exception("handler for %s raised", self.key)
            query.reply_err(
                encode(ErrorReply(code="internal_error", message=f"{type(exc).__name__}: {exc}")),
                encoding=encoding_of(ErrorReply),
            )


def call(
    session: zenoh.Session,
    key: str,
    request: msgspec.Struct | None,
    reply_type: type[Rep],
    *,
    timeout: float = DEFAULT_TIMEOUT_S,
) -> Rep:
    """Query ``key`` with ``request`` and return the typed reply.

    Raises:
        RemoteError: the service replied with an error (``code`` is the remote code).
        ServiceUnavailable: no reply within ``timeout`` wall seconds (also what an ACL
            denial looks like).
        CodecError: the reply was malformed.
    """
    payload = encode(request) if request is not None else None
    replies = session.get(
        key,
        payload=payload,
        encoding=encoding_of(type(request)) if request is not None else None,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout,
    )
    for reply in replies:
        if reply.ok is not None:
            return decode(_payload_bytes(reply.ok.payload), reply_type)
        raw = _payload_bytes(reply.err.payload if reply.err is not None else None)
        if raw == ZENOH_TIMEOUT_REPLY:
            # A queryable matched but did not answer in time (e.g. a frozen process).
            raise ServiceUnavailable(f"{key} did not answer within {timeout:.1f} s")
        try:
            error = decode(raw, ErrorReply)
        except CodecError:
            raise RemoteError(f"{key}: undecodable error reply {raw[:80]!r}") from None
        raise RemoteError(error.message, code=error.code)
    raise ServiceUnavailable(f"no reply from {key} within {timeout:.1f} s")


GoalState = Literal["accepted", "executing", "succeeded", "aborted", "canceled", "rejected"]


class GoalHandle:
    """Server-side state of one goal; the executor reads ``cancel_requested``."""

    def __init__(self, goal_id: str, goal: Any) -> None:
        self.goal_id = goal_id
        self.goal = goal
        self.state: GoalState = "accepted"
        self.cancel_requested = threading.Event()
        self.result: msgspec.Struct | None = None
        self.error_code = ""
        self.error_message = ""
        self.done = threading.Event()


class ActionServer:
    """Serves an action on :class:`ActionKeys`.

    ``validate(goal)`` runs in the goal query and raises :class:`AmberError` to reject
    at once. Accepted goals run one at a time on a worker thread through
    ``execute(handle, publish_feedback) -> result``; a new goal preempts the running one
    (as Nav2 does for navigate-to-pose). Results are kept for the last 256 goals.
    """

    KEEP_RESULTS = 256

    def __init__(
        self,
        session: zenoh.Session,
        keys: ActionKeys,
        goal_type: type[Any],
        feedback_type: type[Any],
        execute: Callable[[GoalHandle, Callable[[msgspec.Struct], None]], msgspec.Struct],
        validate: Callable[[Any], None] | None = None,
    ) -> None:
        self.keys = keys
        self._execute = execute
        self._validate = validate
        self._feedback = TypedPublisher(session, keys.feedback, feedback_type)
        self._lock = threading.Lock()
        self._goals: OrderedDict[str, GoalHandle] = OrderedDict()
        self._current: GoalHandle | None = None
        self._pending = threading.Condition(self._lock)
        self._queue: list[GoalHandle] = []
        self._servers = [
            QueryServer(session, keys.goal, goal_type, self._on_goal),
            QueryServer(session, keys.cancel, CancelRequest, self._on_cancel),
            QueryServer(session, keys.result, ResultRequest, self._on_result),
        ]
        self._worker = threading.Thread(target=self._run, name=f"action:{keys.goal}", daemon=True)
        self._worker.start()

    @property
    def current(self) -> GoalHandle | None:
        """The executing goal, if any."""
        with self._lock:
            return self._current

    def _on_goal(self, goal: Any) -> GoalAccepted:
        if self._validate is not None:
            self._validate(goal)
        handle = GoalHandle(uuid.uuid4().hex[:16], goal)
        with self._lock:
            if self._current is not None:
                self._current.cancel_requested.set()
            for queued in self._queue:
                queued.state = "canceled"
                queued.done.set()
            self._queue = [handle]
            self._goals[handle.goal_id] = handle
            while len(self._goals) > self.KEEP_RESULTS:
                self._goals.popitem(last=False)
            self._pending.notify_all()
        return GoalAccepted(goal_id=handle.goal_id)

    def _on_cancel(self, request: CancelRequest) -> ActionStatus:
        with self._lock:
            handle = self._goals.get(request.goal_id)
            if handle is None:
                raise AmberError(f"unknown goal id {request.goal_id!r}", code="unknown_goal")
            if handle in self._queue:
                self._queue.remove(handle)
                handle.state = "canceled"
                handle.done.set()
            handle.cancel_requested.set()
        return self._status(handle)

    def _on_result(self, request: ResultRequest) -> ActionStatus:
        with self._lock:
            handle = self._goals.get(request.goal_id)
        if handle is None:
            raise AmberError(f"unknown goal id {request.goal_id!r}", code="unknown_goal")
        if request.wait_s > 0:
            handle.done.wait(min(request.wait_s, 30.0))
        return self._status(handle)

    @staticmethod
    def _status(handle: GoalHandle) -> ActionStatus:
        return ActionStatus(
            goal_id=handle.goal_id,
            state=handle.state,
            error_code=handle.error_code,
            error_message=handle.error_message,
            result=encode(handle.result) if handle.result is not None else b"",
        )

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._queue:
                    self._pending.wait()
                handle = self._queue.pop(0)
                self._current = handle
                handle.state = "executing"
            try:
                handle.result = self._execute(handle, self._feedback.put)
                handle.state = "canceled" if handle.cancel_requested.is_set() else "succeeded"
            except AmberError as exc:
                handle.state = "canceled" if handle.cancel_requested.is_set() else "aborted"
                handle.error_code, handle.error_message = exc.code, exc.message
            except Exception as exc:
                log.exception("action %s failed", self.keys.goal)
                handle.state = "aborted"
                handle.error_code, handle.error_message = "internal_error", str(exc)
            finally:
                with self._lock:
                    self._current = None
                handle.done.set()


class ActionClient(Generic[Rep]):
    """Client side of an action: send a goal, wait for the result, cancel."""

    def __init__(self, session: zenoh.Session, keys: ActionKeys, result_type: type[Rep]) -> None:
        self.session = session
        self.keys = keys
        self.result_type = result_type

    def send(self, goal: msgspec.Struct, *, timeout: float = DEFAULT_TIMEOUT_S) -> str:
        """Send ``goal``; returns its goal id. Raises :class:`RemoteError` if rejected."""
        return call(self.session, self.keys.goal, goal, GoalAccepted, timeout=timeout).goal_id

    def status(
        self, goal_id: str, *, wait_s: float = 0.0, timeout: float = DEFAULT_TIMEOUT_S
    ) -> ActionStatus:
        """Fetch the state of ``goal_id``, waiting up to ``wait_s`` on the server for it to end."""
        return call(
            self.session,
            self.keys.result,
            ResultRequest(goal_id=goal_id, wait_s=wait_s),
            ActionStatus,
            timeout=timeout + wait_s,
        )

    def cancel(self, goal_id: str, *, timeout: float = DEFAULT_TIMEOUT_S) -> ActionStatus:
        """Request cancellation of ``goal_id``."""
        return call(
            self.session,
            self.keys.cancel,
            CancelRequest(goal_id=goal_id),
            ActionStatus,
            timeout=timeout,
        )

    def result(self, status: ActionStatus) -> Rep:
        """Decode the result of a finished goal, raising :class:`RemoteError` if it failed."""
        if status.state != "succeeded":
            raise RemoteError(
                status.error_message or f"goal {status.goal_id} ended {status.state}",
                code=status.error_code or status.state,
            )
        return decode(status.result, self.result_type)

    def wait(self, goal_id: str, *, timeout: float, poll_s: float = 5.0) -> ActionStatus:
        """Wait (wall clock) for ``goal_id`` to end, polling with long-poll result queries.

        Raises:
            ServiceUnavailable: if it does not end within ``timeout``.
        """
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise ServiceUnavailable(f"goal {goal_id} did not finish within {timeout:.0f} s")
            status = self.status(goal_id, wait_s=min(poll_s, remaining))
            if status.state not in ("accepted", "executing"):
                return status
