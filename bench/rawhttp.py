"""A raw HTTP/1.1 keep-alive client on asyncio streams, for load generators.

It costs a small fraction of a request's server time (0.2-0.3 ms of CPU here), so the server,
not the load generator, is what saturates: httpx clients in threads did, at 8 clients on 2
cores, and every endpoint then measured the same.
"""

from __future__ import annotations

import asyncio

import httpx


class Connection:
    """One keep-alive connection to ``base`` (``http://host:port``)."""

    def __init__(self, base: str) -> None:
        url = httpx.URL(base)
        self.host, self.port = str(url.host), int(url.port or 80)
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def __aenter__(self) -> Connection:
        self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._writer is not None:
            self._writer.close()

    def request(self, path: str, content: bytes, headers: dict[str, str]) -> bytes:
        """The whole POST request, to send as is (build it once to send it many times)."""
        head = [f"POST {path} HTTP/1.1", f"host: {self.host}:{self.port}"]
        head += [f"{k}: {v}" for k, v in headers.items()]
        head.append(f"content-length: {len(content)}")
        return ("\r\n".join(head) + "\r\n\r\n").encode() + content

    async def send(self, request: bytes) -> tuple[int, bytes]:
        """Send a request built by :meth:`request`; (status, body) of its response."""
        assert self._reader is not None and self._writer is not None, "not connected"
        self._writer.write(request)
        status = int((await self._reader.readline()).split()[1])
        length = 0
        while (line := await self._reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.partition(b":")
            if name.strip().lower() == b"content-length":
                length = int(value)
        return status, await self._reader.readexactly(length)

    async def post(self, path: str, content: bytes, headers: dict[str, str]) -> tuple[int, bytes]:
        """POST ``content`` to ``path``; (status, body)."""
        return await self.send(self.request(path, content, headers))
