"""An HTTP/1.1 relay that drops a plan stream's connection between two events, for the tests.

The relay sits between a client and a service on loopback. It forwards each
request and answer as it is, and records the requests; the first answer that
is an event stream it forwards event by event and cuts after ``cut_after``
refinement events (and ``extra_bytes`` of the next one, to cut inside an
event). After the cut it can refuse connections (closed before a byte is
read) and hold the ones after those until :meth:`CuttingProxy.release`, so a
test can restart the service behind it while the client is reconnecting.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass
from typing import BinaryIO

from live import free_port

HOLD_TIMEOUT_S = 120


@dataclass(frozen=True)
class Request:
    """A request the relay forwarded."""

    method: str
    path: str
    headers: dict[str, str]
    body: bytes


def _read_head(reader: BinaryIO) -> list[bytes] | None:
    """The lines of a message head, without the blank line; None at a clean end of stream."""
    lines: list[bytes] = []
    while True:
        line = reader.readline()
        if not line:
            if lines:
                raise ConnectionError("the stream ended inside a message head")
            return None
        if line in (b"\r\n", b"\n"):
            return lines
        lines.append(line.rstrip(b"\r\n"))


def _headers(lines: list[bytes]) -> dict[str, str]:
    fields = (line.decode("latin-1").split(":", 1) for line in lines[1:])
    return {name.strip().lower(): value.strip() for name, value in fields}


def _head_bytes(lines: list[bytes]) -> bytes:
    return b"".join(line + b"\r\n" for line in lines) + b"\r\n"


def _chunk_frame(data: bytes) -> bytes:
    return f"{len(data):x}\r\n".encode() + data + b"\r\n"


def _chunks(reader: BinaryIO) -> Iterator[bytes]:
    """The data of a chunked body, chunk by chunk (trailers dropped)."""
    while True:
        size = int(reader.readline().split(b";", 1)[0].strip(), 16)
        if size == 0:
            while reader.readline() not in (b"\r\n", b"\n", b""):
                pass
            return
        data = reader.read(size)
        reader.readline()
        yield data


def _refinements_end(payload: bytes, wanted: int) -> int | None:
    """The offset just past the ``wanted``-th complete refinement event, or None."""
    seen = start = 0
    while True:
        end = payload.find(b"\n\n", start)
        if end < 0:
            return None
        end += 2
        if payload[start:end].startswith(b"event: refinement\n"):
            seen += 1
            if seen == wanted:
                return end
        start = end


class CuttingProxy:
    """A relay on a free loopback port in front of ``127.0.0.1:upstream_port``.

    Parameters
    ----------
    upstream_port : int
    cut_after : int
        Refinement events of the first event stream forwarded before the cut.
    extra_bytes : int
        Bytes of the stream after those events forwarded before the cut.
    refuse : int
        Connections after the cut closed at once.
    hold : bool
        Whether the connections after the refused ones wait for :meth:`release`.
    """

    def __init__(
        self,
        upstream_port: int,
        cut_after: int,
        extra_bytes: int = 0,
        refuse: int = 0,
        hold: bool = False,
    ) -> None:
        self.upstream_port = upstream_port
        self.cut_after = cut_after
        self.extra_bytes = extra_bytes
        self.refuse = refuse
        self.cut = threading.Event()
        self.refused = 0
        self.requests: list[Request] = []
        self._gate = threading.Event()
        if not hold:
            self._gate.set()
        self._lock = threading.Lock()
        self._listener = socket.create_server(("127.0.0.1", free_port()))
        self.url = f"http://127.0.0.1:{self._listener.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def release(self) -> None:
        """Let held connections through to the service."""
        self._gate.set()

    def close(self) -> None:
        """Stop accepting connections."""
        self._listener.close()

    def __enter__(self) -> CuttingProxy:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def stream_requests(self) -> list[Request]:
        """The plan stream requests forwarded, in order."""
        with self._lock:
            return [r for r in self.requests if r.path.split("?")[0].endswith("/plan/stream")]

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        with client:
            if self.cut.is_set():
                with self._lock:
                    refuse = self.refused < self.refuse
                    self.refused += refuse
                if refuse:
                    return
                if not self._gate.wait(HOLD_TIMEOUT_S):
                    return
            try:
                upstream = socket.create_connection(("127.0.0.1", self.upstream_port))
            except OSError:
                return
            with upstream, suppress(OSError, ConnectionError, ValueError):
                self._relay(client, upstream)

    def _relay(self, client: socket.socket, upstream: socket.socket) -> None:
        """Forward requests and answers on one connection until either side closes it."""
        from_client = client.makefile("rb")
        from_upstream = upstream.makefile("rb")
        while True:
            head = _read_head(from_client)
            if head is None:
                return
            headers = _headers(head)
            body = from_client.read(int(headers.get("content-length", "0")))
            method, path, _ = head[0].decode("latin-1").split(" ", 2)
            with self._lock:
                self.requests.append(Request(method, path, headers, body))
            upstream.sendall(_head_bytes(head) + body)
            answer = _read_head(from_upstream)
            if answer is None:
                return
            answer_headers = _headers(answer)
            client.sendall(_head_bytes(answer))
            is_stream = answer_headers.get("content-type", "").startswith("text/event-stream")
            if answer_headers.get("transfer-encoding", "").lower() == "chunked":
                with self._lock:
                    cutting = is_stream and not self.cut.is_set()
                if cutting:
                    self._forward_and_cut(from_upstream, client)
                    return
                for data in _chunks(from_upstream):
                    client.sendall(_chunk_frame(data))
                client.sendall(b"0\r\n\r\n")
            else:
                status = int(answer[0].split(b" ", 2)[1])
                if status not in (204, 304) and method != "HEAD":
                    client.sendall(from_upstream.read(int(answer_headers["content-length"])))

    def _forward_and_cut(self, from_upstream: BinaryIO, client: socket.socket) -> None:
        """Forward an event stream up to the cut, then close the client's connection."""
        payload = b""
        sent = 0
        for data in _chunks(from_upstream):
            payload += data
            end = _refinements_end(payload, self.cut_after)
            limit = len(payload) if end is None else min(len(payload), end + self.extra_bytes)
            if limit > sent:
                client.sendall(_chunk_frame(payload[sent:limit]))
                sent = limit
            if end is not None and sent == end + self.extra_bytes:
                break
        client.shutdown(socket.SHUT_RDWR)
        self.cut.set()
