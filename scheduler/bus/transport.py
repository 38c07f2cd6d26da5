"""Transports: a small byte-pipe interface, and its one implementation over pyserial.

Every port goes through ``serial.serial_for_url``, so one code path serves device
paths (``/dev/ttyUSB0``), ``socket://host:port`` (serial device servers),
``rfc2217://host:port``, ``loop://`` and ``sim://`` (the in-process line of simulated
receivers, whose URL handler is ``scheduler.sim.protocol_sim``). Device paths are
opened exclusively (``flock``), so a second program cannot write to the same line.

pyserial's errors become :class:`~scheduler.errors.TransportError` (cannot open or
configure) and :class:`~scheduler.errors.PortLostError` (failed while in use), each
one line that names the port.

A transport on a real serial device is *UART-paced* (``uart_paced``): its driver's
``out_waiting`` counts the bytes the UART has still to send, so the arbiter can keep
one frame queued behind the one on the wire and let the UART keep time. A pty (its
buffer drains as fast as the other side reads), ``socket://``, ``rfc2217://``,
``loop://`` and ``sim://`` are not, and are paced by the arbiter's clock.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import socket
import stat
import sys
import urllib.parse
from collections.abc import Callable
from typing import Protocol

import serial
import serial.rfc2217

if sys.platform != "win32":
    from serial.serialposix import Serial as PosixSerial
else:  # pragma: no cover - the project runs on POSIX; Windows ports take the slow path
    PosixSerial = None


from scheduler.bus.pacing import LineFormat
from scheduler.errors import PortLostError, TransportError


def _locked_write() -> Callable[[int, bytes, int], int] | None:
    """libc's ``write`` called without releasing the interpreter lock (None where
    there is no such libc). ``os.write`` releases it for every call: any thread that
    waits for the lock takes it, and the writer then waits up to the switch interval
    to get it back, once per frame. With 16 lines stepped by one thread and another
    thread submitting, the writes of one round no longer followed each other but came
    ~0.5 ms apart. A non-blocking write of one frame returns in microseconds, so it
    is made holding the lock."""
    if sys.platform == "win32":  # pragma: no cover
        return None
    try:
        libc = ctypes.PyDLL(None, use_errno=True)
        write = libc.write
    except (OSError, AttributeError):  # pragma: no cover - no dynamic libc
        return None
    write.argtypes = (ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
    write.restype = ctypes.c_ssize_t
    return write


_LOCKED_WRITE = _locked_write()

# serial_for_url looks up "<package>.protocol_<scheme>" in these packages, in order.
SIM_HANDLER_PACKAGE = "scheduler.sim"
if SIM_HANDLER_PACKAGE not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append(SIM_HANDLER_PACKAGE)

DEFAULT_WRITE_TIMEOUT = 2.0
# pyserial's rfc2217:// client refuses any write_timeout (NotImplementedError from
# rfc2217.Serial._reconfigure_port, pyserial 3.5): such ports open without one, and
# their writes are bounded by a timeout on the socket instead (see _bound_writes).
_NO_WRITE_TIMEOUT = frozenset({"rfc2217"})
_PYSERIAL_PREFIX = re.compile(r"^(?:\[Errno \d+\] )?could not open port \S+: ", re.IGNORECASE)
_REASONS = {
    errno.ENOENT: "no such device",
    errno.EACCES: "permission denied (is the user in the dialout group?)",
    errno.EBUSY: "device busy",
    errno.EAGAIN: "in use by another program (it holds the exclusive lock)",
    errno.ENXIO: "no such device (unplugged?)",
    errno.ENODEV: "no such device (unplugged?)",
    errno.EIO: "input/output error (unplugged?)",
}


class Transport(Protocol):
    """A byte pipe to a telemetry line. ``write`` sends everything or raises."""

    @property
    def url(self) -> str: ...

    @property
    def is_open(self) -> bool: ...

    def write(self, data: bytes) -> None: ...

    def read(self, size: int, timeout: float | None) -> bytes:
        """Up to ``size`` bytes; fewer (or none) when ``timeout`` seconds pass first."""
        ...

    def close(self) -> None: ...


TransportFactory = Callable[[], Transport]

# Linux pty slaves (/dev/pts/N: majors 136-143), the legacy BSD-style pty pair (majors
# 2 and 3) and the multiplexer /dev/ptmx (5, 2): terminals whose "output buffer" drains
# as fast as the other side reads, not at the line's rate.
_PTY_MAJORS = frozenset({2, 3, *range(136, 144)})
_PTMX = (5, 2)
_PTY_NAME = re.compile(r"^/dev/(pts/\d+|pty[p-za-e][0-9a-f]|tty[p-za-e][0-9a-f]|ttys\d+)$")


def is_pty(fd: int, path: str) -> bool:
    """Whether the open terminal ``fd`` (opened from ``path``) is a pseudo-terminal."""
    try:
        info = os.fstat(fd)
    except OSError:
        return False
    if sys.platform.startswith("linux") and stat.S_ISCHR(info.st_mode):
        device = (os.major(info.st_rdev), os.minor(info.st_rdev))
        return device[0] in _PTY_MAJORS or device == _PTMX
    return bool(_PTY_NAME.match(os.path.realpath(path)))


def is_device_path(url: str) -> bool:
    return "://" not in url


def normalise_url(url: str) -> str:
    """One spelling per line: a device path resolved through symlinks
    (``/dev/serial/by-id/...`` and ``/dev/ttyUSB0`` are one port), a URL's scheme
    lower-cased, a ``sim://`` URL reduced to its line's name."""
    text = url.strip()
    if is_device_path(text):
        return os.path.realpath(text)
    scheme, _, rest = text.partition("://")
    scheme = scheme.lower()
    if scheme == "sim":
        # The line is its name: "sim://yard?addresses=1-8" and "sim://yard" are one line.
        name = urllib.parse.urlsplit(text).netloc or "default"
        return f"sim://{name}"
    return f"{scheme}://{rest}"


# pyserial folds some failures into the text of a SerialException, without an errno.
_TEXT_REASONS = (
    ("Inappropriate ioctl for device", "not a serial device"),
    (
        "Connection refused",
        "connection refused (nothing listens there, or a device server that takes one "
        "client at a time already has one)",
    ),
)


def _reason(err: BaseException) -> str:
    code = getattr(err, "errno", None)
    if isinstance(code, int) and code in _REASONS:
        return _REASONS[code]
    text = str(err).strip() or type(err).__name__
    for needle, reason in _TEXT_REASONS:
        if needle in text:
            return reason
    return _PYSERIAL_PREFIX.sub("", text)


def _check_network_url(text: str) -> None:
    """socket:// and rfc2217:// need HOST:PORT; pyserial's own complaint is cryptic."""
    parts = urllib.parse.urlsplit(text)
    if parts.scheme.lower() not in ("socket", "rfc2217"):
        return
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None:
        raise TransportError(
            f"cannot open port {text}: a {parts.scheme.lower()}:// URL needs HOST:PORT, "
            "e.g. socket://10.0.0.5:4001"
        )


class SerialTransport:
    """A pyserial port behind :class:`Transport`."""

    def __init__(self, port: serial.SerialBase, url: str) -> None:
        self._port = port
        self._url = url
        self._timeout: float | None = port.timeout
        # pyserial's RFC 2217 client renegotiates the line settings with the device
        # server each time its timeout is set (SerialBase.timeout calls
        # _reconfigure_port: about 100 ms, and the server may reprogram its UART), yet
        # its read timeout only bounds a wait on its own queue: that one is set alone.
        self._local_timeout = isinstance(port, serial.rfc2217.Serial)
        # A POSIX serial port's descriptor (non-blocking, as pyserial opens it): a frame
        # goes out in one os.write, with pyserial's loop (a Timeout and a select per
        # call, ~40% of a write's 40 us on a pty) only for a write the driver cuts short.
        self._fd: int | None = None
        self._uart_paced = False
        self._locked_write: Callable[[int, bytes, int], int] | None = None
        if PosixSerial is not None and isinstance(port, PosixSerial) and port.fd is not None:
            self._fd = port.fd
            self._uart_paced = is_device_path(url) and not is_pty(port.fd, url)
            with contextlib.suppress(OSError):
                if not os.get_blocking(port.fd):
                    self._locked_write = _LOCKED_WRITE

    @property
    def uart_paced(self) -> bool:
        """Whether ``out_waiting`` tells when the UART has sent the bytes written."""
        return self._uart_paced

    def out_waiting(self) -> int:
        """Bytes written but not yet sent by the port (its driver's output buffer)."""
        try:
            return int(getattr(self._port, "out_waiting"))  # noqa: B009 - not on SerialBase
        except (serial.SerialException, OSError, ValueError, TypeError) as err:
            raise PortLostError(f"port {self._url} lost: {_reason(err)}") from err

    @property
    def url(self) -> str:
        return self._url

    @property
    def is_open(self) -> bool:
        return bool(self._port.is_open)

    def write(self, data: bytes) -> None:
        if self._fd is not None:
            try:
                done = self._write_fd(self._fd, data)
            except BlockingIOError:
                done = 0
            except OSError as err:
                raise PortLostError(f"port {self._url} lost: {_reason(err)}") from err
            if done == len(data):
                return
            data = data[done:]
        try:
            written = self._port.write(data)
        except serial.SerialTimeoutException as err:
            raise PortLostError(f"port {self._url}: write timed out (line stuck?)") from err
        except (serial.SerialException, OSError, ValueError, TypeError) as err:
            # pyserial raises TypeError/ValueError on some ports closed under it.
            raise PortLostError(f"port {self._url} lost: {_reason(err)}") from err
        if written is not None and written != len(data):
            raise PortLostError(f"port {self._url}: wrote {written} of {len(data)} bytes")

    def _write_fd(self, fd: int, data: bytes) -> int:
        """One write to the port's descriptor: how many bytes it took."""
        write = self._locked_write
        if write is None:
            return os.write(fd, data)
        done = write(fd, data, len(data))
        if done >= 0:
            return done
        code = ctypes.get_errno()
        if code in (errno.EAGAIN, errno.EINTR):
            return 0  # the driver's buffer is full: pyserial's loop waits for room
        raise OSError(code, os.strerror(code))

    def read(self, size: int, timeout: float | None) -> bytes:
        try:
            if timeout != self._timeout:
                # Setting the timeout reconfigures the port on some platforms: only on change.
                if self._local_timeout:
                    setattr(self._port, "_timeout", timeout)  # noqa: B010 - not public
                else:
                    self._port.timeout = timeout
                self._timeout = timeout
            return bytes(self._port.read(size))
        except (serial.SerialException, OSError, ValueError, TypeError) as err:
            raise PortLostError(f"port {self._url} lost: {_reason(err)}") from err

    def close(self) -> None:
        # Closing a vanished port fails, and there is nothing left to release.
        with contextlib.suppress(serial.SerialException, OSError):
            self._port.close()

    def __repr__(self) -> str:
        return f"<SerialTransport {self._url}>"


def open_transport(
    url: str, fmt: LineFormat | None = None, *, write_timeout: float = DEFAULT_WRITE_TIMEOUT
) -> SerialTransport:
    """Open ``url`` with the line format ``fmt`` (9600 8N1 by default)."""
    fmt = fmt or LineFormat()
    text = url.strip()
    if not text:
        raise TransportError("no port given (a device path such as /dev/ttyUSB0, or a URL)")
    _check_network_url(text)
    stop_bits = int(fmt.stop_bits) if fmt.stop_bits.is_integer() else fmt.stop_bits
    scheme = "" if is_device_path(text) else text.partition("://")[0].lower()
    own_timeout = scheme not in _NO_WRITE_TIMEOUT
    try:
        port = serial.serial_for_url(
            text,
            baudrate=fmt.baud,
            bytesize=fmt.data_bits,
            parity=fmt.parity,
            stopbits=stop_bits,
            timeout=None,
            write_timeout=write_timeout if own_timeout else None,
            # flock on POSIX device paths; URL handlers have no such thing (None).
            exclusive=True if is_device_path(text) else None,
        )
    except (serial.SerialException, OSError, ValueError, NotImplementedError) as err:
        raise TransportError(f"cannot open port {text}: {_reason(err)}") from err
    if not own_timeout:
        _bound_writes(port, write_timeout)
    return SerialTransport(port, text)


def _bound_writes(port: serial.SerialBase, write_timeout: float) -> None:
    """Bound a network port's writes by a timeout on its socket.

    pyserial's RFC 2217 client writes with ``socket.sendall`` on the socket it
    connected with a 5 s timeout; a timeout ends the send (pyserial raises
    SerialException, a lost port here). Its reader thread takes a timeout on ``recv``
    as a cue to look again, so the shorter timeout costs nothing there.
    """
    sock = getattr(port, "_socket", None)
    if isinstance(sock, socket.socket):
        sock.settimeout(write_timeout)
