"""Bytes in and out of one socket or serial port: udpin, udpout, tcp, serial. No MAVLink here.

Non-blocking, each with a file descriptor so the caller can `select` on it. `recvfrom()`
returns (data, source): the source address on a listening UDP socket (several senders can
reach it; `quadlink.mavlink.binding` decides whom to believe), None on the point-to-point
kinds (a connected `udpout` socket, which the kernel lets hear only its peer; TCP; serial).
"""
from __future__ import annotations

import errno
import os
import socket
from dataclasses import dataclass


class LinkError(RuntimeError):
    """The MAVLink connection failed; the message says what was tried and what happened."""


class ConnectError(LinkError):
    """No usable autopilot at the given URL (nothing listening, wrong port, no heartbeat)."""


class BadUrl(ValueError):
    """A connection URL that cannot be parsed (a usage error, not a link failure)."""


@dataclass(frozen=True, slots=True)
class Endpoint:
    kind: str  # "udpin" | "udpout" | "tcp" | "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 57600

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    url = url.strip()
    for prefix, kind in (("udpin:", "udpin"), ("udp:", "udpin"), ("udpout:", "udpout"),
                         ("tcp:", "tcp")):
        if url.startswith(prefix):
            rest = url[len(prefix):]
            host, sep, port = rest.rpartition(":")
            if not sep or not host or not port.isdigit() or not (0 < int(port) < 65536):
                raise BadUrl(f"bad connection URL {url!r}: expected {prefix}HOST:PORT, e.g. {prefix}127.0.0.1:14540")
            return Endpoint(kind, host, int(port))
    if url.startswith("/dev/") or url.upper().startswith("COM"):
        dev, sep, baud = url.partition(",")
        if sep and not baud.isdigit():
            raise BadUrl(f"bad serial URL {url!r}: expected DEVICE,BAUD, e.g. /dev/ttyACM0,57600")
        return Endpoint("serial", device=dev, baud=int(baud) if sep else 57600)
    raise BadUrl(f"bad connection URL {url!r}: use udpin:HOST:PORT, udpout:HOST:PORT, "
                 f"tcp:HOST:PORT or a serial DEVICE[,BAUD] (e.g. /dev/ttyACM0,57600)")


# --------------------------------------------------------------------------- transports


class Transport:
    """Non-blocking bytes in, bytes out. `recv()` returns b"" when nothing is waiting."""

    endpoint: Endpoint
    refused = 0  # ICMP port-unreachable / connection-refused events seen (udpout, tcp)

    def fileno(self) -> int:
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        raise NotImplementedError

    def recv(self) -> bytes:
        raise NotImplementedError

    def recvfrom(self):
        """(data, source address); the source is None on a point-to-point transport."""
        return self.recv(), None

    def close(self) -> None:
        raise NotImplementedError


class UdpTransport(Transport):
    """udpin: bind, and reply to the address the link bound to (`peer`, set by `Link`).
    udpout: send to a fixed address from a connected socket, which the kernel lets hear
    only that address; an ICMP port-unreachable (nothing listening there) is counted in
    `refused`."""

    def __init__(self, ep: Endpoint):
        self.endpoint = ep
        self.refused = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._peer = None
        try:
            if ep.kind == "udpin":
                self._sock.bind((ep.host, ep.port))
            else:
                self._sock.bind(("0.0.0.0", 0))
                self._peer = (socket.gethostbyname(ep.host), ep.port)
                self._sock.connect(self._peer)  # so ICMP errors come back to us
        except OSError as e:
            self._sock.close()
            if e.errno == errno.EADDRINUSE:
                raise ConnectError(f"cannot listen on {ep.host}:{ep.port}: the port is already in use "
                                   f"(another quadlink, QGroundControl or MAVProxy listening?)") from None
            raise ConnectError(f"cannot open {ep}: {e.strerror or e}") from None

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        try:
            if self.endpoint.kind == "udpout":
                self._sock.send(data)
            elif self._peer is not None:
                self._sock.sendto(data, self._peer)
        except ConnectionRefusedError:
            self.refused += 1
        except BlockingIOError:
            pass  # kernel buffer full: a lost datagram, as on any UDP link

    def recv(self) -> bytes:
        return self.recvfrom()[0]

    def recvfrom(self):
        try:
            data, addr = self._sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except ConnectionRefusedError:
            self.refused += 1
            return b"", None
        return data, (addr if self.endpoint.kind == "udpin" else None)

    @property
    def multi_sender(self) -> bool:
        return self.endpoint.kind == "udpin"

    @property
    def peer(self):
        return self._peer

    @peer.setter
    def peer(self, addr) -> None:
        if self.endpoint.kind == "udpin":   # udpout's peer is the connected address, fixed
            self._peer = addr

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    def __init__(self, ep: Endpoint, timeout_s: float):
        self.endpoint = ep
        self.refused = 0
        try:
            self._sock = socket.create_connection((ep.host, ep.port), timeout=max(0.1, timeout_s))
        except ConnectionRefusedError:
            raise ConnectError(f"nothing listening at tcp:{ep.host}:{ep.port} (connection refused): "
                               f"is the autopilot running and is this its MAVLink TCP port?") from None
        except (socket.timeout, TimeoutError):
            raise ConnectError(f"no answer from tcp:{ep.host}:{ep.port} within {timeout_s:.1f} s "
                               f"(host down or port filtered?)") from None
        except OSError as e:
            raise ConnectError(f"cannot connect to tcp:{ep.host}:{ep.port}: {e.strerror or e}") from None
        self._sock.setblocking(False)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.closed_by_peer = False

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        try:
            self._sock.sendall(data)
        except (BlockingIOError, BrokenPipeError, ConnectionResetError):
            pass

    def recv(self) -> bytes:
        try:
            data = self._sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except ConnectionResetError:
            self.closed_by_peer = True
            return b""
        if not data:
            self.closed_by_peer = True
        return data

    def close(self) -> None:
        self._sock.close()


class SerialTransport(Transport):
    """A serial port in raw mode through termios (no pyserial needed)."""

    def __init__(self, ep: Endpoint):
        import termios
        import tty
        self.endpoint = ep
        self.refused = 0
        baud_const = getattr(termios, f"B{ep.baud}", None)
        if baud_const is None:
            raise ConnectError(f"unsupported baud rate {ep.baud} for {ep.device}")
        try:
            self._fd = os.open(ep.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as e:
            raise ConnectError(f"cannot open serial port {ep.device}: {e.strerror}") from None
        try:
            tty.setraw(self._fd)
            attrs = termios.tcgetattr(self._fd)
            attrs[4] = attrs[5] = baud_const
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        except termios.error as e:
            os.close(self._fd)
            raise ConnectError(f"{ep.device} is not a serial port ({e})") from None

    def fileno(self) -> int:
        return self._fd

    def send(self, data: bytes) -> None:
        try:
            os.write(self._fd, data)
        except BlockingIOError:
            pass

    def recv(self) -> bytes:
        try:
            return os.read(self._fd, 4096)
        except (BlockingIOError, InterruptedError):
            return b""

    def close(self) -> None:
        os.close(self._fd)


def open_transport(ep: Endpoint, timeout_s: float = 5.0) -> Transport:
    if ep.kind in ("udpin", "udpout"):
        return UdpTransport(ep)
    if ep.kind == "tcp":
        return TcpTransport(ep, timeout_s)
    return SerialTransport(ep)
