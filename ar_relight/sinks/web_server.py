"""The live viewer's event loop on its own daemon thread, named ``"web"``: started listening,
stopped within a time budget (the threading model is in :mod:`ar_relight.sinks.web`)."""

import asyncio
import concurrent.futures
import contextlib
import errno
import logging
import os
import socket
import threading
import time

from ar_relight.core.errors import ParameterError

log = logging.getLogger(__name__)

HTTP_SHUTDOWN_TIMEOUT_S = 0.1  # per connection, after the streams have been ended


class ServerThread:
    """Serve ``handlers`` (:class:`~ar_relight.sinks.web_handlers.Handlers`) on ``host``:``port``
    from a loop on its own thread; the loop and its events go into ``state``."""

    def __init__(self, handlers, state, host, port):
        self.handlers, self.state, self.host, self.port = handlers, state, host, port
        self.loop = self.thread = self.runner = None
        self.bound_port = None

    def start(self):
        """Start the thread; return once listening. A port or host that cannot be listened
        on is refused (``ParameterError`` naming it)."""
        loop = asyncio.new_event_loop()
        ready, outcome = threading.Event(), {}
        self.loop = self.state.loop = loop
        self.thread = threading.Thread(target=self._run, args=(loop, ready, outcome),
                                       name="web", daemon=True)
        self.thread.start()
        ready.wait()
        error = outcome.get("error")
        if error is not None:
            self.thread.join()
            if isinstance(error, socket.gaierror):
                raise ParameterError("host", f"cannot resolve {self.host!r}: {error}") \
                    from error
            if isinstance(error, OSError):
                reason = os.strerror(error.errno).lower() if error.errno else str(error)
                what = "host" if error.errno == errno.EADDRNOTAVAIL else "port"
                raise ParameterError(what, f"cannot listen on {self.host}:{self.port}: "
                                            f"{reason}") from error
            raise error

    def stop(self, timeout):
        """End every stream and WebSocket, stop the loop and join the thread, within about
        ``timeout`` + 0.2 s."""
        t0 = time.perf_counter()
        loop, thread = self.loop, self.thread
        if not thread.is_alive():
            return
        future = asyncio.run_coroutine_threadsafe(self._shutdown(timeout), loop)
        try:
            future.result(timeout + 0.1)
        except concurrent.futures.TimeoutError:
            future.cancel()
            log.warning("the live viewer did not shut down within %.1f s", timeout)
        except Exception:
            log.exception("error while shutting down the live viewer")
        with contextlib.suppress(RuntimeError):  # the loop already ended
            loop.call_soon_threadsafe(loop.stop)
        thread.join(max(0.05, t0 + timeout + 0.2 - time.perf_counter()))

    def _run(self, loop, ready, outcome):
        asyncio.set_event_loop(loop)
        try:
            try:
                loop.run_until_complete(self._setup())
            except BaseException as e:
                outcome["error"] = e
                return
            finally:
                ready.set()
            loop.run_forever()
        finally:
            _close_loop(loop)

    async def _setup(self):
        from aiohttp import web

        self.state.frame_event, self.state.change_event = asyncio.Event(), asyncio.Event()
        # handler_cancellation: a stream waiting for the next frame learns at once that its
        # client left, instead of at the next write.
        runner = web.AppRunner(self.handlers.app(), access_log=None, handler_cancellation=True,
                               shutdown_timeout=HTTP_SHUTDOWN_TIMEOUT_S)
        await runner.setup()
        try:
            await web.TCPSite(runner, self.host, self.port).start()
        except BaseException:
            await runner.cleanup()
            raise
        self.runner = runner
        self.bound_port = runner.addresses[0][1]

    async def _shutdown(self, budget):
        loop = asyncio.get_running_loop()
        deadline = loop.time() + budget
        self.state.stopping = True
        self.state.pulse()  # streams and pushers see stopping and return
        await self.handlers.end_all(budget)
        try:
            if self.runner is not None:
                await asyncio.wait_for(self.runner.cleanup(),
                                       timeout=max(0.05, deadline - loop.time() + 0.05))
        finally:
            self.handlers.abort_transports()
            await asyncio.sleep(0)  # let the aborts close their sockets


def _close_loop(loop):
    try:
        tasks = asyncio.all_tasks(loop)
        for task in tasks:
            task.cancel()
        if tasks:
            loop.run_until_complete(asyncio.wait(tasks, timeout=0.1))
        loop.run_until_complete(loop.shutdown_asyncgens())
    finally:
        loop.close()
