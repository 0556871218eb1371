"""The meshcat server on localhost that a replay or a live view owns and stops."""

from __future__ import annotations

import contextlib
import io
import subprocess
import threading
from typing import Any, Self

from .scene import load_meshcat


# -- a meshcat server ------------------------------------------------------------------------
def _drain(stream: Any) -> None:
    for _ in iter(stream.readline, b""):
        pass


class Server:
    """A meshcat server on localhost (a subprocess), stopped by :meth:`close`."""

    def __init__(self) -> None:
        meshcat = load_meshcat()
        with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints the URL
            self.window = meshcat.visualizer.ViewerWindow(
                zmq_url=None, start_server=True, server_args=[]
            )
        self.url: str = self.window.web_url
        self.process: subprocess.Popen[bytes] | None = self.window.server_proc
        # The server logs to its pipes; read them so that it never blocks on a full pipe.
        self._drains = [
            threading.Thread(target=_drain, args=(stream,), daemon=True)
            for stream in (self.window.server_proc.stdout, self.window.server_proc.stderr)
        ]
        for thread in self._drains:
            thread.start()

    def close(self) -> None:
        """Stop the server (idempotent)."""
        process, self.process = self.process, None
        if process is None:
            return
        self.window.zmq_socket.close(linger=0)
        process.terminate()
        try:
            process.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        for thread in self._drains:
            thread.join(timeout=2.0)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def connect(viewer: Any) -> tuple[Server | None, Any]:
    """A window to draw in: the given visualizer's, or that of a new server."""
    if viewer is None:
        server = Server()
        return server, server.window
    window = getattr(viewer, "window", None)
    if window is None or not hasattr(window, "send"):
        raise TypeError(f"viewer must be a meshcat.Visualizer; got {type(viewer).__name__}.")
    return None, window


# -- replay ----------------------------------------------------------------------------------
class OwnsServer:
    """A context manager that stops the meshcat server it started (a given viewer keeps running)."""

    _server: Any = None

    def close(self) -> None:
        """Stop the meshcat server this object started (a given viewer is left running)."""
        if self._server is not None:
            self._server.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
