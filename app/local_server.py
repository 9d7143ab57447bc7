"""What the project's local pages share: a request handler that answers only its own address (127.0.0.1 or
localhost with its port, so a page elsewhere that rebinds its name to 127.0.0.1 is refused), takes changes
only from its own page, sends nothing cacheable or sniffable, and logs nothing."""

from __future__ import annotations

import json
from http.server import BaseHTTPRequestHandler


class LocalHandler(BaseHTTPRequestHandler):
    page = "the page"  # how refusals name the page to open

    def log_message(self, *args):  # quiet: the terminal shows only what the verb prints
        pass

    def _send(self, code: int, body: bytes, kind: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, code: int, doc: dict) -> None:
        self._send(code, json.dumps(doc).encode(), "application/json")

    def _refused(self, changes: bool) -> bool:
        """Answer 403 and return True unless the request is for this server by its own name (`Host`), and, for a
        request that changes anything, from its own page (a same-origin `Origin`)."""
        port = self.server.server_address[1]
        hosts = {f"127.0.0.1:{port}", f"localhost:{port}"}
        reason = None
        if self.headers.get("Host") not in hosts:
            reason = f"wrong Host: open {self.page} at the address it printed"
        elif changes and self.headers.get("Origin") not in {f"http://{h}" for h in hosts}:
            reason = f"changes are accepted only from {self.page} itself"
        if reason:
            self._json(403, {"ok": False, "reason": reason})
        return reason is not None
