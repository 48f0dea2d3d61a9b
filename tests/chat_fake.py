"""A local stand-in for an OpenAI-compatible ``POST /chat/completions`` endpoint."""

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class ChatCompletionsServer:
    """A chat-completions server on 127.0.0.1 (a free port), as a context manager.

    ``answer`` says how to reply: ``("text", s)`` the assistant's text, ``("refusal", s)`` a
    refusal, ``("status", code)`` an HTTP error, ``("raw", bytes)`` a body that is not JSON,
    ``("sleep", seconds)`` an answer that comes too late. ``requests`` records each request's
    path, Authorization header and JSON body.
    """

    def __init__(self):
        endpoint = self
        self.answer, self.requests = ("text", "CHOICE: 0"), []

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                endpoint.requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
                kind, value = endpoint.answer
                if kind == "sleep":
                    time.sleep(value)
                    kind, value = "text", "CHOICE: 0"
                if kind == "status":
                    self._send(value, b'{"error": {"message": "overloaded"}}')
                    return
                if kind == "raw":
                    self._send(200, value)
                    return
                message = {"role": "assistant", "content": value if kind == "text" else None,
                           "refusal": value if kind == "refusal" else None}
                reply = {"id": "chatcmpl-1", "object": "chat.completion", "model": body["model"],
                         "choices": [{"index": 0, "message": message, "finish_reason": "stop"}]}
                self._send(200, json.dumps(reply).encode())

            def _send(self, code, data):
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
