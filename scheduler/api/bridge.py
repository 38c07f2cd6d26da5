"""The wire between the engine and the API's child process: calls out, answers back.

The HTTP server runs in a child process (:mod:`.child`) so that the engine's
interpreter never runs the HTTP stack; the child reaches the engine's
:class:`ControlTarget` over one duplex :class:`multiprocessing.connection.Connection`
(a socket pair). Messages are pickled tuples:

- child to engine: ``("call", n, method, args)``; ``("log", levelno, name, message,
  exc_text)``, a record of the child's to log in the engine; ``("ready",)`` once
  it serves, or ``("failed", message)``;
- engine to child: ``("ok", n, value)``; ``("err", n, module, class name, message)``
  for a :class:`BbvError`, raised again in the child as the same class, so every
  answer keeps its code; ``("bug", n, class name, message)`` for anything else (the
  engine logs it with its traceback; the child answers 500); ``("stop",)``.

The engine's side (:class:`EngineSide`) reads on one thread and runs each call on a
small pool, so that a command waiting for the wire does not hold up a status. The
status is asked for as ``status_bytes``: the engine's own :class:`StatusShare`
answers it (built under the engine's lock at most every ``STATUS_MAX_AGE_S``,
encoded once), and the child keeps the answer as long again, so 200 clients cost
the engine a few builds a second and a few small messages.
"""

from __future__ import annotations

import contextlib
import importlib
import itertools
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing.connection import Connection
from typing import Any

from scheduler.api.share import StatusShare
from scheduler.engine.control import LiveLogTarget, LogTarget, MetricsTarget, TimelineTarget
from scheduler.errors import BbvError, ControlError

log = logging.getLogger("scheduler.engine.control")

STATUS_METHOD = "status_bytes"
# Calls that may change something: each makes the next status a fresh build.
COMMANDS = frozenset(
    {"manual", "hold", "release", "reload", "pause", "unpause", "event", "set_enabled"}
)
OPTIONAL = {
    "metrics": MetricsTarget,
    "timeline_svg": TimelineTarget,
    "log_entries": LogTarget,
    "log_since": LiveLogTarget,
}
WORKERS = 8  # calls into the target at once (commands may wait for the wire)


def capabilities(target: object) -> list[str]:
    """The optional methods ``target`` serves (the child's proxy offers just those)."""
    return [name for name, kind in OPTIONAL.items() if isinstance(target, kind)]


class EngineSide:
    """In the engine: answers the child's calls from ``target`` and logs its records."""

    def __init__(self, conn: Connection, target: object, share: StatusShare[Any]) -> None:
        self._conn, self._target, self._share = conn, target, share
        self._send_lock = threading.Lock()
        self._pool = ThreadPoolExecutor(WORKERS, thread_name_prefix="control-call")
        self.ready: Future[str | None] = Future()  # None: serving; else why it failed
        self._thread = threading.Thread(target=self._read, name="control-bridge", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def send(self, message: tuple[Any, ...]) -> None:
        with self._send_lock, contextlib.suppress(OSError, ValueError):
            self._conn.send(message)

    def close(self, within: float) -> None:
        """Once the child is gone: its end closed, so the reader sees the end of the wire."""
        if self._thread.is_alive():
            self._thread.join(within)
        with contextlib.suppress(OSError):
            self._conn.close()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def _read(self) -> None:
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError, ValueError):
                break
            kind = message[0]
            if kind == "call":
                self._pool.submit(self._call, *message[1:])
            elif kind == "log":
                _log_record(*message[1:])
            elif kind == "ready" and not self.ready.done():
                self.ready.set_result(None)
            elif kind == "failed" and not self.ready.done():
                self.ready.set_result(str(message[1]))
        if not self.ready.done():
            self.ready.set_result("it ended before it served")

    def _call(self, n: int, method: str, args: tuple[Any, ...]) -> None:
        try:
            if method == STATUS_METHOD:
                value: Any = self._share.get()
            elif method in COMMANDS or method in OPTIONAL:
                try:
                    value = getattr(self._target, method)(*args)
                finally:
                    if method in COMMANDS:
                        self._share.invalidate()
            else:
                raise ControlError(f"the control API asked for {method!r}, which is no call")
            answer: tuple[Any, ...] = ("ok", n, value)
        except BbvError as err:
            answer = ("err", n, type(err).__module__, type(err).__qualname__, str(err))
        except Exception as err:
            log.error("control API: %s failed", method, exc_info=err)
            answer = ("bug", n, type(err).__name__, str(err))
        self.send(answer)


def _log_record(levelno: int, name: str, message: str, exc_text: str | None) -> None:
    logger = logging.getLogger(name)
    if logger.isEnabledFor(levelno):
        record = logging.makeLogRecord(
            {"name": name, "levelno": levelno, "levelname": logging.getLevelName(levelno)}
        )
        record.msg, record.exc_text = message, exc_text
        logger.handle(record)


class RemoteTarget:
    """In the child: a :class:`ControlTarget` whose every call runs in the engine.

    Calls come from worker threads; one reader thread hands each answer to its
    caller. ``on_end`` runs when the engine says stop, and when the engine's end
    closes (the engine is gone); then every call waiting and every later one raises
    :class:`EngineStoppingError` (503).
    """

    def __init__(self, conn: Connection, on_end: Callable[[], None]) -> None:
        self._conn, self._on_end = conn, on_end
        self._lock = threading.Lock()
        self._waiting: dict[int, Future[Any]] = {}
        self._numbers = itertools.count(1)
        self._gone = False

    def send(self, message: tuple[Any, ...]) -> None:
        with self._lock, contextlib.suppress(OSError, ValueError):
            self._conn.send(message)

    def read(self) -> None:
        """The reader's loop (its own thread), until the engine's end closes."""
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError, ValueError):
                break
            if message[0] == "stop":
                self._on_end()
                continue
            with self._lock:
                future = self._waiting.pop(message[1], None)
            if future is not None:
                future.set_result(message)
        with self._lock:
            self._gone = True
            waiting, self._waiting = self._waiting, {}
        for future in waiting.values():
            future.set_result(None)
        self._on_end()

    def call(self, method: str, *args: Any) -> Any:
        from scheduler.engine.control import EngineStoppingError

        future: Future[Any] = Future()
        with self._lock:
            if self._gone:
                raise EngineStoppingError("the engine is gone")
            n = next(self._numbers)
            self._waiting[n] = future
            with contextlib.suppress(OSError, ValueError):
                self._conn.send(("call", n, method, args))
        answer = future.result()
        if answer is None:
            raise EngineStoppingError("the engine is gone")
        if answer[0] == "ok":
            return answer[2]
        if answer[0] == "err":
            raise _error(answer[2], answer[3], answer[4])
        raise type(str(answer[2]), (Exception,), {})(answer[3])

    def status_bytes(self) -> bytes:
        data: bytes = self.call(STATUS_METHOD)
        return data

    def status(self) -> dict[str, Any]:  # the protocol's; the app asks for status_bytes
        import json

        answer: dict[str, Any] = json.loads(self.status_bytes())
        return answer

    def manual(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("manual", *args)
        return answer

    def hold(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("hold", *args)
        return answer

    def release(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("release", *args)
        return answer

    def reload(self) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("reload")
        return answer

    def pause(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("pause", *args)
        return answer

    def unpause(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("unpause", *args)
        return answer

    def event(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("event", *args)
        return answer

    def set_enabled(self, *args: Any) -> dict[str, Any]:
        answer: dict[str, Any] = self.call("set_enabled", *args)
        return answer


def remote_target(
    conn: Connection, optional: list[str], on_end: Callable[[], None]
) -> RemoteTarget:
    """A :class:`RemoteTarget` that also offers the optional methods the engine's target
    has (so the app answers 404 for exactly those it lacks)."""

    def forward(name: str) -> Callable[..., Any]:
        def method(self: RemoteTarget, *args: Any) -> Any:
            return self.call(name, *args)

        method.__name__ = name
        return method

    methods = {name: forward(name) for name in optional if name in OPTIONAL}
    kind = type("RemoteTarget", (RemoteTarget,), methods)
    target: RemoteTarget = kind(conn, on_end)
    return target


def _error(module: str, name: str, message: str) -> BbvError:
    """The engine's error as the same class here (its codes follow the class)."""
    try:
        cls = importlib.import_module(module)
        for part in name.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError):
        return ControlError(message)
    if not (isinstance(cls, type) and issubclass(cls, BbvError)):
        return ControlError(message)
    err = cls.__new__(cls)
    Exception.__init__(err, message)
    return err
