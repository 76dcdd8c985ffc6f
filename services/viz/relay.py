"""The older Foxglove subprotocol, ``foxglove.websocket.v1``, on a port of its own: each client
is relayed, frame for frame, to the SDK's server as a client of ``foxglove.sdk.v1``.

The Foxglove SDK's server answers HTTP 400 to a client that does not offer
``foxglove.sdk.v1``, and has no option to accept the older name: Lichtblick releases before
1.23 and every Foxglove Studio build offer only ``foxglove.websocket.v1``. The two are one
protocol under two names (the SDK's server is the successor of ``foxglove-websocket``, which
spoke the old name and is no longer maintained), so a relay that renames the handshake and
copies frames both ways serves the older viewers with everything the SDK's server does, its
checks and limits included, and no second implementation of the protocol to keep up.

The relay reads nothing in the frames. Backpressure goes through: a client that does not read
stops its relay from reading the SDK's connection (bounded buffers on both sides), and the
SDK's per-client backlog then drops that client's oldest messages, as for a direct client; a
client that stops answering pings is closed. A frame larger than :data:`MAX_CLIENT_FRAME` from
a client closes it. Either side closing closes the other.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections import Counter

from cotransport.extras import requires_extra

with requires_extra("viz", "live view"):
    from websockets.asyncio.client import ClientConnection, connect
    from websockets.asyncio.server import Server, ServerConnection, serve
    from websockets.exceptions import ConnectionClosed, InvalidHandshake
    from websockets.typing import Subprotocol

log = logging.getLogger("cotransport.viz")

#: What the older viewers offer, and what the SDK's server requires.
V1 = Subprotocol("foxglove.websocket.v1")
SDK = Subprotocol("foxglove.sdk.v1")
#: The largest frame a client may send (bytes): a subscription list or a parameter request
#: is far smaller; the SDK's server sees nothing larger.
MAX_CLIENT_FRAME = 1 << 20
#: The largest frame of the SDK's server relayed (bytes): the model file is tens of kB.
MAX_SERVER_FRAME = 64 << 20
#: Frames held per direction beyond the kernel's buffers: at most this many per connection.
QUEUE_FRAMES = 16
#: How long a relay waits for the SDK's server to accept it (s).
CONNECT_TIMEOUT_S = 10.0


class V1Relay:
    """A WebSocket server of ``foxglove.websocket.v1`` on ``host:port``, in a thread of its
    own, relaying every client to the SDK's server on ``upstream_host:upstream_port``.

    Args:
        upstream_host: Where the SDK's server is reached.
        upstream_port: Its port.
        host: The address this server binds to.
        port: Its port (0: any free one, :attr:`port` says which).
    """

    def __init__(self, upstream_host: str, upstream_port: int, host: str, port: int) -> None:
        self.upstream = f"ws://{upstream_host}:{upstream_port}"
        self.counts: Counter[str] = Counter()  # connected, refused, closed
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="viz-v1-relay", daemon=True
        )
        self._thread.start()
        started = asyncio.run_coroutine_threadsafe(self._serve(host, port), self._loop)
        try:
            self._server: Server = started.result(CONNECT_TIMEOUT_S)
        except BaseException:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(CONNECT_TIMEOUT_S)
            raise
        self.port: int = self._server.sockets[0].getsockname()[1]

    async def _serve(self, host: str, port: int) -> Server:
        return await serve(
            self._relay,
            host,
            port,
            subprotocols=[V1],  # a client offering no V1 is answered 400, as the SDK does
            compression=None,  # Foxglove's clients do not ask for it; it would cost CPU
            max_size=MAX_CLIENT_FRAME,
            max_queue=QUEUE_FRAMES,
            server_header=None,
            logger=logging.getLogger("cotransport.viz.relay"),
        )

    async def _relay(self, client: ServerConnection) -> None:
        try:
            server = await asyncio.wait_for(
                connect(
                    self.upstream,
                    subprotocols=[SDK],
                    compression=None,
                    max_size=MAX_SERVER_FRAME,
                    max_queue=QUEUE_FRAMES,
                    open_timeout=CONNECT_TIMEOUT_S,
                ),
                CONNECT_TIMEOUT_S,
            )
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            self.counts["refused"] += 1
            log.warning("the SDK's server did not take a relayed client: %s", exc)
            await client.close(1011, "live view unavailable")
            return
        self.counts["connected"] += 1
        pipes = [
            asyncio.create_task(self._pipe(client, server)),
            asyncio.create_task(self._pipe(server, client)),
        ]
        try:
            await asyncio.wait(pipes, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for pipe in pipes:
                pipe.cancel()
            await asyncio.gather(*pipes, return_exceptions=True)
            await asyncio.gather(client.close(), server.close(), return_exceptions=True)
            self.counts["closed"] += 1

    @staticmethod
    async def _pipe(
        source: ServerConnection | ClientConnection, sink: ServerConnection | ClientConnection
    ) -> None:
        """Every frame of ``source`` to ``sink``, text as text and binary as binary; a send
        waits while ``sink`` is behind, so ``source`` is not read meanwhile."""
        with contextlib.suppress(ConnectionClosed):
            async for frame in source:
                await sink.send(frame)

    def close(self) -> None:
        async def stop() -> None:
            self._server.close()
            await self._server.wait_closed()

        with contextlib.suppress(Exception):
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(CONNECT_TIMEOUT_S)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(CONNECT_TIMEOUT_S)
