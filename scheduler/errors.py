"""The one error root of bbv-scheduler and its hierarchy.

Every error the project raises on purpose derives from :class:`BbvError`; the CLI
turns each into one line and a non-zero exit. Library errors are wrapped with
``raise ... from err`` so the cause survives for logs.

::

    BbvError
     ├── UsageError (ValueError)           a command-line value that cannot be used
     │    └── DurationError                a duration outside the one grammar or its limit
     ├── ProtocolError (ValueError)        bytes or values outside the BBV spec
     │    ├── RangeError                   a field outside its range (names both)
     │    ├── SpecGapError                 the spec defines no bytes for this
     │    └── FrameError                   bytes that are not a lawful frame
     ├── BusError                          the line and its single writer
     │    ├── TransportError (OSError)     a port cannot be opened or used
     │    │    └── PortLostError           a port vanished while in use
     │    ├── SecondWriterError            a line already has its arbiter
     │    ├── QueueFullError               back-pressure: the queue is full
     │    ├── LineFormatError (ValueError) baud, data bits, parity or stop bits refused
     │    ├── RecordError (ValueError)     a recorded line file: names file:line
     │    └── LeaseHeldError               another engine holds the bus
     ├── TourError                         a site or tour definition is invalid
     │    └── ValidationError              all problems of a set of files at once
     ├── StoreError                        the database
     │    ├── DatabaseUnavailableError     down, locked, or unreachable
     │    ├── SchemaTooNewError            the database is newer than the code
     │    ├── SchemaTooOldError            the database needs `bbv db upgrade`
     │    ├── ConflictError                a concurrent change won (revision check)
     │    └── NotFoundError                no such tour, job or revision
     │         └── NoDatabaseError         nothing was ever stored at that URL
     └── EngineError                       the daemon and its control API
          ├── ControlError                 the control API refused or is unreachable
          └── MqttError                    the MQTT bridge cannot start (credentials, TLS)
"""

from __future__ import annotations


class BbvError(Exception):
    """Root of every error bbv-scheduler raises on purpose."""


class UsageError(BbvError, ValueError):
    """A command-line value that cannot be used; the message names the option."""


class DurationError(UsageError):
    """A duration (flag, file field, API body) outside the grammar or its limit.

    A ``ValueError`` through :class:`UsageError`, so pydantic validators may raise it."""


class ProtocolError(BbvError, ValueError):
    """Values or bytes outside the BBV telemetry spec."""


class RangeError(ProtocolError):
    """A field outside its lawful range; the message names the field and the range."""

    def __init__(self, field: str, value: object, lo: int, hi: int, note: str = "") -> None:
        self.field, self.value, self.lo, self.hi = field, value, lo, hi
        text = f"{field} must be {lo}-{hi}, got {value!r}"
        super().__init__(f"{text} ({note})" if note else text)


class SpecGapError(ProtocolError):
    """The spec names a command but gives it no bytes (or only proposes it)."""


class FrameError(ProtocolError):
    """Bytes that are not a lawful 8-byte frame (or 12-byte position report)."""


class BusError(BbvError):
    """Problems of a telemetry line and its single writer."""


class TransportError(BusError, OSError):
    """A port that cannot be opened, configured, read or written."""


class PortLostError(TransportError):
    """A port that vanished while in use (USB adapter unplugged, pty closed)."""


class SecondWriterError(BusError):
    """A line that already has an arbiter; only one writer per line is allowed."""


class QueueFullError(BusError):
    """The arbiter's bounded queue is full and the caller asked not to wait."""


class LineFormatError(BusError, ValueError):
    """A line format (baud, data bits, parity, stop bits) outside what a UART can do."""


class RecordError(BusError, ValueError):
    """A file of recorded frames that cannot be read; the message names file:line."""


class LeaseHeldError(BusError):
    """Another engine holds the lease on this bus."""


class TourError(BbvError):
    """A site, tour, job or schedule definition that cannot be used."""


class ValidationError(TourError):
    """Every problem found in a set of files; ``problems`` holds one line each."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        count = len(self.problems)
        head = self.problems[0] if self.problems else "invalid"
        more = f" (and {count - 1} more)" if count > 1 else ""
        super().__init__(f"{head}{more}")


class StoreError(BbvError):
    """Problems of the database that holds tours, runs and the relay journal."""


class DatabaseUnavailableError(StoreError):
    """The database is down, locked or unreachable."""


class SchemaTooNewError(StoreError):
    """The database schema is newer than this code knows."""


class SchemaTooOldError(StoreError):
    """The database schema is older than this code and must be upgraded first."""


class ConflictError(StoreError):
    """Another writer changed the same thing first (optimistic revision check)."""


class NotFoundError(StoreError):
    """No such tour, job or revision."""


class NoDatabaseError(NotFoundError):
    """No database at the URL (or an empty one): a command that only reads made none."""


class EngineError(BbvError):
    """Problems of the running engine."""


class ControlError(EngineError):
    """The control API refused a request or could not be reached."""


class MqttError(EngineError):
    """The MQTT bridge cannot start: a credential variable unset, a TLS file unreadable."""
