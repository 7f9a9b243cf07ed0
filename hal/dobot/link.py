"""Links to a Dobot: byte transport plus request/reply matching, with a per-request timeout.

``SerialLink`` uses pyserial's ``serial_for_url`` so any pyserial URL works (a device path,
``socket://host:port``, ``spy://...``, ``loop://``). ``UdpLink`` talks to the WiFi module with
plain datagrams and accepts replies only from the configured peer address.

A link makes one attempt per ``exchange``; retry policy (and exactly-once semantics for queued
commands) belongs to the driver, which knows which commands are safe to resend.
"""

from __future__ import annotations

import socket
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

from hal.dobot import protocol as p
from hal.errors import NotRespondingError


class Link(ABC):
    """Sends one request frame and returns the first reply frame accepted by ``accept``."""

    timeout: float

    @abstractmethod
    def _send(self, data: bytes) -> None: ...

    @abstractmethod
    def _receive(self, deadline: float) -> list[p.Frame]:
        """Frames that arrived before ``deadline`` (may be empty)."""

    @abstractmethod
    def _flush(self) -> None:
        """Drop whatever arrived before now (late replies to earlier requests)."""

    def exchange(
        self, frame: p.Frame, accept: Callable[[p.Frame], bool], timeout: float | None = None
    ) -> p.Frame | None:
        """One attempt: flush, send, wait up to ``timeout`` for an accepted reply; else ``None``."""
        self._flush()
        self._send(frame.encode())
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            for reply in self._receive(deadline):
                if accept(reply):
                    return reply
            if time.monotonic() >= deadline:
                return None

    def close(self) -> None:  # noqa: B027 - optional
        """Close the transport; safe to call twice."""


class SerialLink(Link):
    """A serial port (or any pyserial URL) at 115200 8N1 by default."""

    def __init__(self, url: str, *, baudrate: int = 115200, timeout: float = 1.0, **kwargs) -> None:
        import serial  # pyserial

        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0.01, **kwargs)
        except (serial.SerialException, ValueError) as exc:
            raise NotRespondingError(f"cannot open serial port {url!r}: {exc}") from None
        self.url = url
        self.timeout = timeout
        self._decoder = p.StreamDecoder()
        self._serial_error = serial.SerialException

    def _send(self, data: bytes) -> None:
        try:
            self.port.write(data)
            self.port.flush()
        except (self._serial_error, OSError) as exc:
            raise NotRespondingError(f"write to {self.url} failed: {exc}") from None

    def _receive(self, deadline: float) -> list[p.Frame]:
        try:
            remaining = max(0.0, deadline - time.monotonic())
            self.port.timeout = min(0.05, remaining)
            data = self.port.read(max(1, self.port.in_waiting))
        except (self._serial_error, OSError) as exc:
            raise NotRespondingError(f"read from {self.url} failed: {exc}") from None
        return self._decoder.feed(data) if data else []

    def _flush(self) -> None:
        try:
            waiting = self.port.in_waiting
            if waiting:
                self.port.read(waiting)
        except (self._serial_error, OSError) as exc:
            raise NotRespondingError(f"read from {self.url} failed: {exc}") from None
        self._decoder.reset()

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing must not raise
            pass


class UdpLink(Link):
    """The WiFi module: one datagram per frame, replies accepted only from ``(host, port)``."""

    def __init__(self, host: str, port: int = 8899, *, timeout: float = 0.4) -> None:
        try:
            infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise NotRespondingError(f"cannot resolve {host!r}: {exc}") from None
        self.peer = infos[0][4][:2]
        self.timeout = timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1" if self.peer[0].startswith("127.") else "0.0.0.0", 0))
        self._decoder = p.StreamDecoder()
        self.rejected = 0  #: datagrams ignored because they came from another address

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
        except OSError as exc:
            peer = f"{self.peer[0]}:{self.peer[1]}"
            raise NotRespondingError(f"send to {peer} failed: {exc}") from None

    def _receive(self, deadline: float) -> list[p.Frame]:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return []
        self.sock.settimeout(remaining)
        try:
            data, addr = self.sock.recvfrom(4096)
        except (TimeoutError, BlockingIOError):
            return []
        except OSError as exc:
            raise NotRespondingError(f"receive from {self.peer[0]} failed: {exc}") from None
        if tuple(addr[:2]) != tuple(self.peer):
            self.rejected += 1
            return []
        self._decoder.reset()  # frames never span datagrams
        return self._decoder.feed(data)

    def _flush(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(4096)
        except (BlockingIOError, OSError):
            pass
        finally:
            self.sock.setblocking(True)

    def close(self) -> None:
        self.sock.close()
