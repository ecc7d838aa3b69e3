"""The one import of viser (the ``viewer`` extra), and a worker that runs only the latest of its jobs."""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable

from monocloth_warp.errors import UserError

INSTALL = "pip install -e '.[viewer]'"


def require_viser():
    """The ``viser`` module, or a :class:`UserError` that says how to install it."""
    try:
        import viser
    except ImportError as err:
        raise UserError(f"the viewer needs viser, an optional extra that is not installed ({err}): {INSTALL}") from None
    return viser


def start_server(host: str, port: int):
    """A viser server on ``host:port`` (0: a free port; a busy one: the next free one). viser prints its
    address panel on stdout whatever ``verbose`` says; it goes to stderr, where progress belongs."""
    viser = require_viser()
    with contextlib.redirect_stdout(sys.stderr):
        server = viser.ViserServer(host=host, port=port, verbose=False)
    server.scene.set_up_direction("+y")  # the project's frame: y up, the body facing +z
    return server


def stop_server(server) -> None:
    """Stop a server (its "Server stopped" line on stderr too)."""
    with contextlib.redirect_stdout(sys.stderr):
        server.stop()


class LatestJobs:
    """One thread that runs submitted jobs, keeping only the latest per key: a render asked for while
    the previous one of the same key still waits replaces it, so slow renders never queue up behind
    a camera that moves on. A job's exception is passed to ``on_error`` and the thread goes on."""

    def __init__(self, on_error: Callable[[BaseException], None]) -> None:
        self._cond = threading.Condition()
        self._pending: dict[object, Callable[[], None]] = {}
        self._stopped = False
        self._running = False
        self._on_error = on_error
        self._thread = threading.Thread(target=self._work, name="monocloth-viewer-renders", daemon=True)
        self._thread.start()

    def submit(self, key: object, job: Callable[[], None]) -> None:
        with self._cond:
            self._pending.pop(key, None)  # re-inserted last: the newest request runs after older keys
            self._pending[key] = job
            self._cond.notify_all()

    def idle(self, timeout: float | None = None) -> bool:
        """Wait until no job is pending or running; False after ``timeout`` seconds."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._pending and not self._running, timeout)

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        self._thread.join(timeout=30)

    def _work(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopped or self._pending)
                if self._stopped:
                    return
                key = next(iter(self._pending))
                job = self._pending.pop(key)
                self._running = True
            try:
                job()
            except Exception as err:
                self._on_error(err)
            finally:
                with self._cond:
                    self._running = False
                    self._cond.notify_all()
