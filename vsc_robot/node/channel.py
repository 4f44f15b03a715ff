"""Channels: how records travel between the simulator and a node, behind one small interface.

The loop and the node speak records (:mod:`vsc_robot.node.protocol`) through two interfaces and
never see a socket, so another transport (iceoryx2 for >= 5 kHz on one host, say) is one more class
and one more address scheme here:

* :class:`ClientChannel` (the simulator's end): ``send(record)``, ``recv(timeout_s) -> record | None``
  (None: nothing arrived in time; raises :class:`ChannelClosed` when the node is gone), ``close()``.
* :class:`ServerChannel` (the node's end, one bound address, any number of simulators over time):
  ``recv(timeout_s) -> (peer, record | None) | None`` (a None record: that peer disconnected),
  ``send(peer, record)``, ``close()``.

Address schemes:

=====================  ==========================================================================
``tcp://HOST:PORT``    ZeroMQ over TCP: the node binds a ROUTER, the simulator connects a DEALER
``ipc:///PATH``        ZeroMQ over a Unix-domain socket (one host)
``rawtcp://HOST:PORT`` plain TCP, each record framed by a u32 little-endian length (no ZeroMQ: a C
                       node needs only the BSD socket API); TCP_NODELAY on both ends
``unix:///PATH``       the same framing over a Unix-domain stream socket (one host)
=====================  ==========================================================================

ROUTER/DEALER rather than REQ/REP: REQ/REP sockets are stuck after a lost reply; a ROUTER serves
whichever simulator speaks and survives one that goes away. The simulator's ZeroMQ end also watches
its socket's disconnect event, so a node that dies ends the run at once instead of at the watchdog.
"""

from __future__ import annotations

import os
import selectors
import socket
import stat
import struct
import time
from collections import deque
from typing import Protocol

from vsc_robot.errors import ScenarioError
from vsc_robot.node.protocol import MAX_RECORD

SCHEMES = ("tcp", "ipc", "rawtcp", "unix")
_LEN = struct.Struct("<I")


class ChannelClosed(ConnectionError):
    """The other end closed the connection (or the process behind it died)."""


class FrameError(ValueError):
    """A length prefix announced more than the protocol's largest record (garbage on the line)."""


class ClientChannel(Protocol):
    """The simulator's end of a channel."""

    address: str

    def send(self, record: bytes) -> None: ...

    def recv(self, timeout_s: float) -> bytes | None: ...

    def close(self) -> None: ...


class ServerChannel(Protocol):
    """The node's end of a channel."""

    address: str

    def send(self, peer, record: bytes) -> None: ...

    def recv(self, timeout_s: float) -> tuple[object, bytes | None] | None: ...

    def close(self) -> None: ...


def parse_address(address: str, where: str = "--node") -> tuple[str, str]:
    """(scheme, rest) of an address, or a one-line ScenarioError naming the allowed forms."""
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in SCHEMES or not rest:
        raise ScenarioError(f"{where} {address}: expected tcp://HOST:PORT or ipc:///PATH (ZeroMQ), rawtcp://HOST:PORT "
                            "or unix:///PATH (plain sockets, length-prefixed records)")
    if scheme in ("tcp", "rawtcp"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ScenarioError(f"{where} {address}: expected {scheme}://HOST:PORT with PORT in 1..65535")
    return scheme, rest


def connect(address: str, connect_timeout_s: float = 5.0) -> ClientChannel:
    """The simulator's end of a channel to the node at ``address``."""
    scheme, rest = parse_address(address)
    if scheme in ("tcp", "ipc"):
        return ZmqClient(address)
    return SocketClient(address, scheme, rest, connect_timeout_s)


def bind(address: str) -> ServerChannel:
    """The node's end of a channel, bound to ``address``."""
    scheme, rest = parse_address(address, "--bind")
    if scheme in ("tcp", "ipc"):
        return ZmqServer(address)
    return SocketServer(address, scheme, rest)


# -- ZeroMQ ---------------------------------------------------------------------------------------------------------

class ZmqClient:
    """DEALER socket connected to a node's ROUTER; disconnects seen through the socket monitor."""

    def __init__(self, address: str):
        import zmq

        self._zmq = zmq
        self.address = address
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.IMMEDIATE, 1)  # queue nothing for a peer that is not connected
        # Connected = the ZMTP handshake succeeded (with IMMEDIATE a send before that would block).
        self._up = getattr(zmq, "EVENT_HANDSHAKE_SUCCEEDED", zmq.EVENT_CONNECTED)
        self.monitor = self.sock.get_monitor_socket(self._up | zmq.EVENT_DISCONNECTED)
        self.connected_once = False
        self.poller = zmq.Poller()
        self.poller.register(self.sock, zmq.POLLIN)
        self.poller.register(self.monitor, zmq.POLLIN)
        try:
            self.sock.connect(address)
        except zmq.ZMQError as exc:
            self.close()
            raise ScenarioError(f"--node {address}: {exc}") from None

    def _events(self) -> None:
        from zmq.utils.monitor import recv_monitor_message

        zmq = self._zmq
        while self.monitor.poll(0):
            ev = recv_monitor_message(self.monitor)["event"]
            if ev == self._up:
                self.connected_once = True
            elif ev == zmq.EVENT_DISCONNECTED and self.connected_once:
                raise ChannelClosed("the node closed the connection")

    def wait_connected(self, timeout_s: float) -> bool:
        """True once the TCP/IPC connection is up (IMMEDIATE: a send before that would block)."""
        end = time.monotonic() + timeout_s
        while not self.connected_once:
            left = end - time.monotonic()
            if left <= 0 or not self.monitor.poll(int(left * 1000) + 1):
                return self.connected_once
            self._events()
        return True

    def send(self, record: bytes) -> None:
        zmq = self._zmq
        try:
            self.sock.send(record, zmq.NOBLOCK)
            return
        except zmq.Again:
            self._events()
        if not self.sock.poll(1000, zmq.POLLOUT):
            raise ChannelClosed("the node is not connected (a send would block)")
        self.sock.send(record, zmq.NOBLOCK)

    def send_nowait(self, record: bytes) -> None:
        """Sends if the connection is up, else drops the record (the last BYE to a node that is gone)."""
        try:
            self.sock.send(record, self._zmq.NOBLOCK)
        except self._zmq.Again:
            pass

    def recv(self, timeout_s: float) -> bytes | None:
        zmq = self._zmq
        end = time.monotonic() + max(timeout_s, 0.0)
        while True:
            try:
                return self.sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                pass
            self._events()
            left = end - time.monotonic()
            if left < 0:
                return None
            self.poller.poll(left * 1000.0)

    def close(self) -> None:
        try:
            self.sock.disable_monitor()
        except Exception:  # noqa: BLE001 - closing: the monitor may be gone already
            pass
        self.monitor.close(0)
        self.sock.close(0)


class ZmqServer:
    """ROUTER socket bound at the node: peers are the simulators' DEALER identities."""

    def __init__(self, address: str):
        import zmq

        self._zmq = zmq
        self.address = address
        self.ctx = zmq.Context.instance()
        self.sock = self.ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        try:
            self.sock.bind(address)
        except zmq.ZMQError as exc:
            self.sock.close(0)
            raise ScenarioError(f"--bind {address}: {exc}") from None

    def send(self, peer, record: bytes) -> None:
        try:
            self.sock.send_multipart([peer, record], self._zmq.NOBLOCK)
        except self._zmq.Again:  # that simulator's queue is full or it is gone: it will time out on its side
            pass

    def recv(self, timeout_s: float):
        zmq = self._zmq
        if not self.sock.poll(max(timeout_s, 0.0) * 1000.0):
            return None
        frames = self.sock.recv_multipart(zmq.NOBLOCK)
        if len(frames) != 2:
            return frames[0], b""  # not one record: garbage, the node answers it as such
        return frames[0], frames[1]

    def close(self) -> None:
        self.sock.close(0)


# -- plain sockets, length-prefixed ---------------------------------------------------------------------------------

def _pop_frame(buf: bytearray) -> bytes | None:
    if len(buf) < 4:
        return None
    (size,) = _LEN.unpack_from(buf)
    if size > MAX_RECORD:
        raise FrameError(f"a length prefix of {size} bytes (at most {MAX_RECORD})")
    if len(buf) < 4 + size:
        return None
    frame = bytes(buf[4:4 + size])
    del buf[:4 + size]
    return frame


def _sockaddr(scheme: str, rest: str):
    if scheme == "unix":
        return socket.AF_UNIX, rest
    host, _, port = rest.rpartition(":")
    return socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET, (host.strip("[]"), int(port))


class SocketClient:
    """A TCP or Unix stream socket to the node; records framed by a u32 little-endian length."""

    def __init__(self, address: str, scheme: str, rest: str, connect_timeout_s: float):
        self.address = address
        family, addr = _sockaddr(scheme, rest)
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        if family != socket.AF_UNIX:
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(connect_timeout_s)
        try:
            self.sock.connect(addr)
        except OSError as exc:
            self.sock.close()
            raise ChannelClosed(f"cannot connect to {address} ({exc.strerror or exc}): is `vsc-robot node` "
                                "running there?") from None
        self.buf = bytearray()
        self.timeout = connect_timeout_s

    def send(self, record: bytes) -> None:
        try:
            self.sock.settimeout(None)
            self.sock.sendall(_LEN.pack(len(record)) + record)
        except OSError as exc:
            raise ChannelClosed(f"the node closed the connection ({exc.strerror or exc})") from None

    def recv(self, timeout_s: float) -> bytes | None:
        end = time.monotonic() + max(timeout_s, 0.0)
        while True:
            frame = _pop_frame(self.buf)
            if frame is not None:
                return frame
            # Past the deadline the socket is still read once without waiting: a record that is there counts.
            self.sock.settimeout(max(end - time.monotonic(), 0.0))
            try:
                chunk = self.sock.recv(65536)
            except (socket.timeout, BlockingIOError):
                return None
            except OSError as exc:
                raise ChannelClosed(f"the node closed the connection ({exc.strerror or exc})") from None
            if not chunk:
                raise ChannelClosed("the node closed the connection")
            self.buf += chunk

    def close(self) -> None:
        self.sock.close()


class SocketServer:
    """A listening TCP or Unix stream socket; each accepted connection is a peer."""

    def __init__(self, address: str, scheme: str, rest: str):
        self.address = address
        family, addr = _sockaddr(scheme, rest)
        self.unix_path = addr if family == socket.AF_UNIX else None
        if self.unix_path:
            _clear_stale_unix_socket(address, self.unix_path)
        self.lsock = socket.socket(family, socket.SOCK_STREAM)
        if family != socket.AF_UNIX:
            self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.lsock.bind(addr)
            self.lsock.listen(8)
        except OSError as exc:
            self.lsock.close()
            raise ScenarioError(f"--bind {address}: {exc.strerror or exc}") from None
        self.lsock.setblocking(False)
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.lsock, selectors.EVENT_READ, None)
        self.conns: dict[int, tuple[socket.socket, bytearray]] = {}
        self.pending: deque = deque()
        self.next_id = 1

    def _drop(self, peer: int) -> None:
        sock, _ = self.conns.pop(peer)
        self.sel.unregister(sock)
        sock.close()
        self.pending.append((peer, None))

    def recv(self, timeout_s: float):
        end = time.monotonic() + max(timeout_s, 0.0)
        while not self.pending:
            left = end - time.monotonic()
            if left < 0:
                return None
            for key, _ in self.sel.select(left):
                if key.data is None:
                    try:
                        sock, _ = self.lsock.accept()
                    except OSError:
                        continue
                    sock.setblocking(True)
                    if sock.family != socket.AF_UNIX:
                        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    peer = self.next_id
                    self.next_id += 1
                    self.conns[peer] = (sock, bytearray())
                    self.sel.register(sock, selectors.EVENT_READ, peer)
                    continue
                peer = key.data
                sock, buf = self.conns[peer]
                try:
                    chunk = sock.recv(65536)
                except OSError:
                    chunk = b""
                if not chunk:
                    self._drop(peer)
                    continue
                buf += chunk
                try:
                    while (frame := _pop_frame(buf)) is not None:
                        self.pending.append((peer, frame))
                except FrameError:
                    self.pending.append((peer, b""))  # garbage: answered as such, then the connection is dropped
                    self._drop(peer)
        return self.pending.popleft()

    def send(self, peer, record: bytes) -> None:
        entry = self.conns.get(peer)
        if entry is None:
            return
        try:
            entry[0].sendall(_LEN.pack(len(record)) + record)
        except OSError:
            self._drop(peer)

    def close(self) -> None:
        for peer in list(self.conns):
            sock, _ = self.conns.pop(peer)
            sock.close()
        self.sel.close()
        self.lsock.close()
        if self.unix_path:
            try:
                os.unlink(self.unix_path)
            except OSError:
                pass


def _clear_stale_unix_socket(address: str, path: str) -> None:
    """A socket file left by a node that died (nothing listens on it) is replaced; anything else is an error."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise ScenarioError(f"--bind {address}: {path} exists and is not a socket")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(path)
    except ConnectionRefusedError:
        os.unlink(path)  # a dead node's socket file
        return
    except OSError as exc:
        raise ScenarioError(f"--bind {address}: {exc.strerror or exc}") from None
    finally:
        probe.close()
    raise ScenarioError(f"--bind {address}: another node is listening there")
