"""The pyserial URL handler for ``sim://NAME[?addresses=1-96]``.

With ``"scheduler.sim"`` in ``serial.protocol_handler_packages`` (see
:func:`install`), ``serial.serial_for_url("sim://yard?addresses=1-8")`` opens the
process-wide simulated line ``yard`` (made on first use, see
:meth:`scheduler.sim.line.SimLine.named`). What is written goes to the receivers;
what is read is their REPORT POSITION answers. ``Serial.line`` is the line itself,
for tests to inspect. Modelled on pyserial's own ``protocol_loop``.

A pyserial handler cannot take arguments, so a line opened this way runs on the
system clock unless a test attaches another first:
``SimLine.named("yard", clock=fake)`` before ``serial_for_url("sim://yard")``.
Writes are accepted at once, as by a pty; a port at settings other than 9600 8N1
reaches the receivers as garbage.
"""

from __future__ import annotations

import urllib.parse
from typing import TYPE_CHECKING

import serial
from serial.serialutil import PortNotOpenError, SerialBase, SerialException, Timeout

from scheduler.errors import BbvError
from scheduler.sim.addresses import parse_addresses
from scheduler.sim.line import SimLine

if TYPE_CHECKING:
    from _typeshed import ReadableBuffer

PACKAGE = "scheduler.sim"
_FORM = '"sim://NAME[?addresses=1-96]", e.g. "sim://yard?addresses=1-8,12"'
_RECEIVER_SETTINGS = (9600, serial.EIGHTBITS, serial.PARITY_NONE, serial.STOPBITS_ONE)


def install() -> None:
    """Let ``serial.serial_for_url`` open ``sim://`` URLs (idempotent)."""
    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)


def parse_url(url: str) -> tuple[str, tuple[int, ...] | None]:
    """The line name and the addresses asked for (None: whatever the line has)."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "sim":
        raise SerialException(f"expected a URL of the form {_FORM}, not {url!r}")
    if parts.path not in ("", "/"):
        raise SerialException(f"{url!r}: a sim URL has no path; expected {_FORM}")
    name = parts.netloc or "default"
    addresses: tuple[int, ...] | None = None
    try:
        options = urllib.parse.parse_qs(parts.query, keep_blank_values=True, strict_parsing=False)
    except ValueError as err:
        raise SerialException(f"{url!r}: {err}") from err
    for option, values in options.items():
        if option != "addresses":
            raise SerialException(f"{url!r}: unknown option {option!r}; expected {_FORM}")
        try:
            addresses = parse_addresses(values[-1])
        except BbvError as err:
            raise SerialException(f"{url!r}: {err}") from err
    return name, addresses


class Serial(SerialBase):
    """A port onto a simulated line."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        self.line: SimLine | None = None
        self._cancelled = False
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self.port is None:
            raise SerialException("Port must be configured before it can be used.")
        name, addresses = parse_url(self.port)
        try:
            self.line = SimLine.named(name, addresses)
        except BbvError as err:
            raise SerialException(str(err)) from err
        self._reconfigure_port()
        self.is_open = True
        self.reset_input_buffer()

    def close(self) -> None:
        if self.is_open:
            self.is_open = False
            if self.line is not None:
                self.line.wake()
        super().close()

    def _reconfigure_port(self) -> None:
        if not isinstance(self.baudrate, int) or not 0 < self.baudrate < 2**32:
            raise ValueError(f"invalid baudrate: {self.baudrate!r}")

    def _settings_match(self) -> bool:
        settings = (self.baudrate, self.bytesize, self.parity, self.stopbits)
        return settings == _RECEIVER_SETTINGS

    def _open_line(self) -> SimLine:
        if not self.is_open or self.line is None:
            raise PortNotOpenError()
        return self.line

    @property
    def in_waiting(self) -> int:
        return self._open_line().in_waiting

    @property
    def out_waiting(self) -> int:
        self._open_line()
        return 0

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` answer bytes, waiting as long as ``timeout`` allows."""
        line = self._open_line()
        # None blocks until ``size`` bytes come (or close / cancel_read).
        timeout = None if self.timeout is None else Timeout(self.timeout)
        data = bytearray()
        while len(data) < size:
            data += line.read(size - len(data))
            if self._cancelled:
                # Like pyserial's POSIX port, a cancel ends the read in progress or,
                # if none is, the next one.
                self._cancelled = False
                break
            expired = timeout is not None and timeout.expired()
            if len(data) >= size or expired or not self.is_open:
                break
            line.wait_readable(
                None if timeout is None else timeout.time_left(),
                give_up=lambda: self._cancelled or not self.is_open,
            )
        return bytes(data)

    def write(self, b: ReadableBuffer, /) -> int | None:
        line = self._open_line()
        return line.write(bytes(b), framing_ok=self._settings_match())

    def cancel_read(self) -> None:
        self._cancelled = True
        if self.line is not None:
            self.line.wake()

    def cancel_write(self) -> None:
        """Writes never block here; nothing to cancel."""

    def reset_input_buffer(self) -> None:
        self._open_line().reset_input_buffer()

    def reset_output_buffer(self) -> None:
        self._open_line()

    def _update_break_state(self) -> None:
        """A break on a simulated line does nothing."""

    def _update_rts_state(self) -> None:
        """RS422 telemetry has no handshake lines."""

    def _update_dtr_state(self) -> None:
        """RS422 telemetry has no handshake lines."""

    @property
    def cts(self) -> bool:
        self._open_line()
        return True

    @property
    def dsr(self) -> bool:
        self._open_line()
        return True

    @property
    def ri(self) -> bool:
        self._open_line()
        return False

    @property
    def cd(self) -> bool:
        self._open_line()
        return True
