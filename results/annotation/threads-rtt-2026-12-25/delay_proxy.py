"""A TCP proxy that holds every chunk for a fixed delay in each direction, to stand for a
database on another host (the kernel here has no netem).

    python delay_proxy.py LISTEN_PORT TARGET_PORT DELAY_MS

Order is kept per direction; asyncio's timers have millisecond resolution, so use whole
milliseconds."""

import asyncio
import sys
import time

LISTEN, TARGET, DELAY = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) / 1000


async def pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def send() -> None:
        while True:
            due, data = await queue.get()
            if not data:
                writer.close()
                return
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            writer.write(data)
            await writer.drain()

    sender = asyncio.create_task(send())
    try:
        while data := await reader.read(65536):
            queue.put_nowait((time.monotonic() + DELAY, data))
    finally:
        queue.put_nowait((0.0, b""))
        await sender


async def handle(client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter) -> None:
    server_r, server_w = await asyncio.open_connection("127.0.0.1", TARGET)
    await asyncio.gather(pump(client_r, server_w), pump(server_r, client_w))


async def main() -> None:
    server = await asyncio.start_server(handle, "127.0.0.1", LISTEN)
    async with server:
        await server.serve_forever()


asyncio.run(main())
