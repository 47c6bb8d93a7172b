"""A small Foxglove WebSocket client (standard library only), for tests and the benchmark.

It speaks the Foxglove WebSocket protocol (subprotocol ``foxglove.sdk.v1`` by default) over
a plain RFC 6455 client written here (no extension, no TLS): it reads ``serverInfo``,
``advertise``, ``unadvertise`` and ``status`` (JSON text frames) and the binary *Message
Data* (opcode 1: ``uint32`` subscription id, ``uint64`` log time [ns], payload) and *Time*
(opcode 2: ``uint64`` [ns]) frames, all little endian; it sends ``subscribe`` and
``unsubscribe``. It is independent of the Foxglove SDK, whose server it talks to, so a test
with it checks the server from the outside.

Example::

    with FoxgloveClient("127.0.0.1", 8765) as c:
        c.wait_for_topics(["/joint_states"], timeout=10)
        sub = c.subscribe_topic("/joint_states")
        frames = c.collect(sub, count=10, timeout=10)   # [(log_time_ns, payload), ...]
"""

from __future__ import annotations

import base64
import collections
import hashlib
import json
import os
import socket
import struct
import time

__all__ = ["FoxgloveClient", "ProtocolError", "SUBPROTOCOL"]

#: The subprotocol of the Foxglove SDK's WebSocket server.
SUBPROTOCOL = "foxglove.sdk.v1"
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455, section 1.3
#: Seconds :meth:`FoxgloveClient.wait_for_topics` waits after the advertisements.
SETTLE_S = 0.2
_TEXT, _BINARY, _CLOSE, _PING, _PONG, _CONT = 0x1, 0x2, 0x8, 0x9, 0xA, 0x0


class ProtocolError(RuntimeError):
    """The server broke the WebSocket handshake or framing, or closed the connection."""


class FoxgloveClient:
    """A blocking Foxglove WebSocket client.

    Parameters
    ----------
    host : str
        Server address.
    port : int
        Server port.
    subprotocol : str, optional
        Offered in the handshake; the server must select it.
    timeout : float, optional
        Seconds to connect and to complete the handshake.

    Attributes
    ----------
    server_info : dict or None
        The ``serverInfo`` message.
    channels : dict
        Advertised channels, id -> the channel's JSON object (``topic``, ``encoding``,
        ``schemaName``, ``schema``, ``schemaEncoding``).
    statuses : list of dict
        Every ``status`` message received.
    messages : collections.deque
        Received Message Data frames not yet taken: ``(subscription_id, log_time_ns,
        payload)``.
    times : list of int
        Every Time frame's timestamp [ns].

    Raises
    ------
    OSError
        The connection failed.
    ProtocolError
        The handshake failed (not a WebSocket server, or another subprotocol).
    """

    def __init__(self, host: str, port: int, subprotocol: str = SUBPROTOCOL,
                 timeout: float = 10.0):
        self.server_info = None
        self.channels: dict[int, dict] = {}
        self.statuses: list[dict] = []
        self.messages: collections.deque = collections.deque()
        self.times: list[int] = []
        self.closed = False
        self._next_sub = 1
        self._subs: dict[int, int] = {}  # subscription id -> channel id
        self._buf = bytearray()
        self._fragments: list[bytes] = []
        self._frag_op = None
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        try:
            self._handshake(host, int(port), subprotocol, timeout)
        except BaseException:
            self.sock.close()
            raise

    # ------------------------------------------------------------------ WebSocket
    def _handshake(self, host, port, subprotocol, timeout):
        key = base64.b64encode(os.urandom(16)).decode()
        request = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                   f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                   f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {subprotocol}\r\n\r\n")
        self.sock.sendall(request.encode())
        end = time.monotonic() + timeout
        while b"\r\n\r\n" not in self._buf:
            if time.monotonic() > end:
                raise ProtocolError("no handshake response")
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ProtocolError("connection closed during the handshake")
            self._buf += chunk
        head, rest = bytes(self._buf).split(b"\r\n\r\n", 1)
        self._buf = bytearray(rest)
        lines = head.decode("latin-1").split("\r\n")
        if len(lines[0].split()) < 2 or lines[0].split()[1] != "101":
            raise ProtocolError(f"handshake refused: {lines[0]!r}")
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        if headers.get("sec-websocket-accept") != accept:
            raise ProtocolError("bad Sec-WebSocket-Accept in the handshake")
        if headers.get("sec-websocket-protocol") != subprotocol:
            raise ProtocolError(f"server selected subprotocol "
                                f"{headers.get('sec-websocket-protocol')!r}, not {subprotocol!r}")
        self.subprotocol = subprotocol

    def _send_frame(self, opcode: int, payload: bytes = b"") -> None:
        head = bytes([0x80 | opcode])
        n = len(payload)
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack("!H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack("!Q", n)
        mask = os.urandom(4)  # a client masks every frame (RFC 6455, 5.3)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def _parse(self):
        """``(fin, opcode, payload)`` of the first complete frame in the buffer (consumed),
        or None while it is incomplete (a timeout in between loses nothing)."""
        buf = self._buf
        if len(buf) < 2:
            return None
        b0, b1 = buf[0], buf[1]
        n, i = b1 & 0x7F, 2
        if n == 126:
            if len(buf) < 4:
                return None
            n, i = struct.unpack_from("!H", buf, 2)[0], 4
        elif n == 127:
            if len(buf) < 10:
                return None
            n, i = struct.unpack_from("!Q", buf, 2)[0], 10
        mask = None
        if b1 & 0x80:
            if len(buf) < i + 4:
                return None
            mask, i = bytes(buf[i:i + 4]), i + 4
        if len(buf) < i + n:
            return None
        payload = bytes(buf[i:i + n])
        del buf[:i + n]
        if mask:
            payload = bytes(b ^ mask[k % 4] for k, b in enumerate(payload))
        return b0 & 0x80, b0 & 0x0F, payload

    def _read_frame(self):
        """One complete data message ``(opcode, payload)``; control frames handled here."""
        while True:
            frame = self._parse()
            if frame is None:
                chunk = self.sock.recv(1 << 18)  # a timeout here leaves the buffer intact
                if not chunk:
                    self.closed = True
                    raise ProtocolError("connection closed by the server")
                self._buf += chunk
                continue
            fin, opcode, payload = frame
            if opcode == _PING:
                self._send_frame(_PONG, payload)
                continue
            if opcode == _PONG:
                continue
            if opcode == _CLOSE:
                self.closed = True
                try:
                    self._send_frame(_CLOSE, payload[:2])
                except OSError:
                    pass
                raise ProtocolError("connection closed by the server")
            if opcode == _CONT:
                self._fragments.append(payload)
                if fin:
                    data, op = b"".join(self._fragments), self._frag_op
                    self._fragments, self._frag_op = [], None
                    return op, data
                continue
            if not fin:
                self._fragments, self._frag_op = [payload], opcode
                continue
            return opcode, payload

    # ------------------------------------------------------------------ protocol
    def poll(self, timeout: float = 0.1) -> bool:
        """Read and handle one message if one arrives within ``timeout`` s (True if so)."""
        self.sock.settimeout(timeout)
        try:
            opcode, payload = self._read_frame()
        except (TimeoutError, BlockingIOError):  # nothing within the timeout (0: at once)
            return False
        if opcode == _TEXT:
            self._on_json(json.loads(payload.decode("utf-8")))
        elif opcode == _BINARY and payload:
            op = payload[0]
            if op == 1:
                sub, log_time = struct.unpack_from("<IQ", payload, 1)
                self.messages.append((sub, log_time, payload[13:]))
            elif op == 2:
                self.times.append(struct.unpack_from("<Q", payload, 1)[0])
        return True

    def _on_json(self, msg: dict) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg.get("channels", []):
                self.channels[int(ch["id"])] = ch
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(int(cid), None)
        elif op == "status":
            self.statuses.append(msg)

    def send_json(self, msg: dict) -> None:
        """Send one JSON text message."""
        self._send_frame(_TEXT, json.dumps(msg).encode("utf-8"))

    def topics(self) -> dict[str, dict]:
        """Advertised channels by topic."""
        return {ch["topic"]: ch for ch in self.channels.values()}

    def wait_for(self, predicate, timeout: float) -> bool:
        """Poll until ``predicate()`` is true (True) or ``timeout`` s pass (False)."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.poll(min(0.1, max(0.0, end - time.monotonic())) or 0.01)
        return True

    def wait_for_topics(self, topics, timeout: float = 10.0, settle: float = SETTLE_S) -> bool:
        """Wait until every topic of ``topics`` is advertised, then ``settle`` s more.

        The settling is for the server: foxglove-sdk 0.30.3 sends a client the advertisement
        of a new channel and registers the channel for that client just after
        (``ConnectedClient::advertise_channels``), so a subscribe that a fast client sends in
        between is refused as an unknown channel (seen in about 1 of 15 connections made
        while the channels appear).
        """
        if not self.wait_for(lambda: set(topics) <= set(self.topics()), timeout):
            return False
        end = time.monotonic() + settle
        while time.monotonic() < end:
            self.poll(max(0.001, end - time.monotonic()))
        return True

    def subscribe(self, channel_ids) -> list[int]:
        """Subscribe to channels by id (unknown ids too: the server must cope); return the
        subscription ids."""
        subs = []
        for cid in channel_ids:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = int(cid)
            subs.append({"id": sid, "channelId": int(cid)})
        self.send_json({"op": "subscribe", "subscriptions": subs})
        return [s["id"] for s in subs]

    def subscribe_topic(self, topic: str) -> int:
        """Subscribe to an advertised topic; return the subscription id (KeyError if the
        topic is not advertised)."""
        return self.subscribe([self.topics()[topic]["id"]])[0]

    def unsubscribe(self, subscription_ids) -> None:
        """End subscriptions."""
        ids = [int(s) for s in subscription_ids]
        for s in ids:
            self._subs.pop(s, None)
        self.send_json({"op": "unsubscribe", "subscriptionIds": ids})

    def take(self, subscription_id: int) -> list[tuple[int, bytes]]:
        """Remove and return the received frames of one subscription: ``[(log_time_ns,
        payload)]`` in arrival order."""
        keep, out = collections.deque(), []
        for sub, log_time, payload in self.messages:
            (out.append((log_time, payload)) if sub == subscription_id
             else keep.append((sub, log_time, payload)))
        self.messages = keep
        return out

    def collect(self, subscription_id: int, count: int, timeout: float = 10.0):
        """Poll until ``count`` frames of a subscription arrived (or ``timeout``); return
        them as :meth:`take` does."""
        self.wait_for(lambda: sum(1 for m in self.messages if m[0] == subscription_id)
                      >= count, timeout)
        return self.take(subscription_id)

    # ------------------------------------------------------------------ ending
    def close(self) -> None:
        """Close the connection politely (a close frame, then the socket)."""
        if not self.closed:
            try:
                self._send_frame(_CLOSE, struct.pack("!H", 1000))
            except OSError:
                pass
        self.closed = True
        self.sock.close()

    def vanish(self) -> None:
        """Drop the connection without a close frame (a client that disappears)."""
        self.closed = True
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except OSError:
            pass
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
