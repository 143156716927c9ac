"""A scripted OpenAI-compatible Chat Completions server on 127.0.0.1 for the fault tests.

Each request takes the next scripted ``Action`` (the last one repeats); tests switch the script
between calls. Requests are recorded (path, headers, parsed body) so tests can check what was sent.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest


@dataclass
class Action:
    status: int = 200
    body: bytes = b""
    headers: dict = field(default_factory=dict)
    delay: float = 0.0


def envelope(content, usage=(100, 20), finish="stop") -> dict:
    doc = {"choices": [{"index": 0, "finish_reason": finish, "message": {"role": "assistant", "content": content}}]}
    if usage is not None:
        doc["usage"] = {"prompt_tokens": usage[0], "completion_tokens": usage[1]}
    return doc


def reply(obj, usage=(100, 20), fence=False, delay=0.0) -> Action:
    """A 200 whose message content is ``obj`` as JSON (a str is sent as it is)."""
    text = obj if isinstance(obj, str) else json.dumps(obj)
    if fence:
        text = "Here it is:\n```json\n" + text + "\n```"
    return Action(body=json.dumps(envelope(text, usage)).encode(), delay=delay)


def null_content(usage=(100, 0)) -> Action:
    return Action(body=json.dumps(envelope(None, usage)).encode())


def empty_choices() -> Action:
    return Action(body=json.dumps({"choices": [], "usage": {"prompt_tokens": 100, "completion_tokens": 0}}).encode())


def http_error(code: int, headers: dict | None = None, body: bytes = b'{"error": {"message": "nope"}}') -> Action:
    return Action(status=code, body=body, headers=headers or {})


class FakeChatServer:
    def __init__(self):
        self.script: list[Action] = [reply({})]
        self.requests: list[dict] = []
        self._lock = threading.Lock()
        fake = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                with fake._lock:
                    fake.requests.append({"path": self.path, "headers": dict(self.headers), "body": body,
                                          "t": time.monotonic()})
                    action = fake.script.pop(0) if len(fake.script) > 1 else fake.script[0]
                if action.delay:
                    time.sleep(action.delay)
                try:
                    self.send_response(action.status)
                    self.send_header("Content-Type", "application/json")
                    for k, v in action.headers.items():
                        self.send_header(k, v)
                    self.send_header("Content-Length", str(len(action.body)))
                    self.end_headers()
                    self.wfile.write(action.body)
                except (BrokenPipeError, ConnectionResetError):  # the client gave up first: the point
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self._thread.start()

    def set(self, *actions: Action) -> None:
        with self._lock:
            self.script = list(actions)
            self.requests = []

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server(monkeypatch):
    """A FakeChatServer on 127.0.0.1 for one test (proxies off: urllib would route 127.0.0.1 there)."""
    for var in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    fake = FakeChatServer()
    yield fake
    fake.close()
