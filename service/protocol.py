"""uvicorn's HTTP/1.1 protocol (h11) with its own parse errors answered like every other error of
the service: a JSON body ``{"error": "invalid_request", "detail": ...}`` instead of plain text (a
bad Content-Length, a malformed request line or header never reaches the app)."""

from __future__ import annotations

import json

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol


class JsonErrorH11Protocol(H11Protocol):
    def send_400_response(self, msg: str) -> None:
        body = json.dumps({"error": "invalid_request", "detail": f"malformed HTTP request ({msg.rstrip('.')})"}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                   (b"connection", b"close")]
        try:
            self.transport.write(self.conn.send(h11.Response(status_code=400, headers=headers, reason=b"Bad Request")))
            self.transport.write(self.conn.send(h11.Data(data=body)))
            self.transport.write(self.conn.send(h11.EndOfMessage()))
        except h11.LocalProtocolError:  # the connection's state does not allow an answer any more
            pass
        self.transport.close()
