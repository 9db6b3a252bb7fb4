"""`scenemotion browse OUT --serve`: a local read-only HTTP server for an output folder.

Needed for the 3D player only: Chromium and Firefox refuse fetch/XHR from a file:// page, so a page opened
from disk lists and sorts the samples but cannot read their motion.glb by itself. Loopback by default.
"""

from __future__ import annotations

import functools
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any


class _Handler(SimpleHTTPRequestHandler):
    """Static files of one folder, with the glTF media type and no request log on stderr."""

    extensions_map = {**SimpleHTTPRequestHandler.extensions_map, ".glb": "model/gltf-binary",
                      ".js": "text/javascript", ".json": "application/json"}

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 — the base class' name
        """Quiet: the CLI prints the URL once; errors still reach the browser as status codes."""


def make_server(out: str | Path, port: int = 8000, host: str = "127.0.0.1") -> ThreadingHTTPServer:
    """A server (not yet serving) of folder `out` at host:port (port 0: any free one; see `server_port`)."""
    handler = functools.partial(_Handler, directory=str(Path(out).resolve()))
    return ThreadingHTTPServer((host, port), handler)
