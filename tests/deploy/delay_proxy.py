"""A TCP relay that delays every chunk by a fixed time in each direction: link latency where tc netem is missing.

usage: python delay_proxy.py LISTEN_HOST LISTEN_PORT TARGET_HOST TARGET_PORT DELAY_MS
Bytes are relayed unchanged (TLS passes through end to end), in order, each chunk released DELAY_MS after it
arrived; prints "listening" once it accepts connections.
"""

from __future__ import annotations

import asyncio
import sys
import time


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, delay_s: float) -> None:
    queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

    async def release() -> None:
        while True:
            due, data = await queue.get()
            if not data:
                break
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.create_task(release())
    try:
        while data := await reader.read(65536):
            queue.put_nowait((time.monotonic() + delay_s, data))
    except (ConnectionError, OSError):
        pass
    queue.put_nowait((0.0, b""))
    await task


async def main(listen_host: str, listen_port: int, host: str, port: int, delay_ms: float) -> None:
    delay_s = delay_ms / 1000.0

    async def on_client(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            ur, uw = await asyncio.open_connection(host, port)
        except OSError:
            w.close()
            return
        await asyncio.gather(_pipe(r, uw, delay_s), _pipe(ur, w, delay_s), return_exceptions=True)

    server = await asyncio.start_server(on_client, listen_host, listen_port)
    print("listening", flush=True)
    async with server:
        await server.serve_forever()


if __name__ == "__main__":
    lh, lp, th, tp, d = sys.argv[1:6]
    asyncio.run(main(lh, int(lp), th, int(tp), float(d)))
