"""OpenAIReasoner against a scripted fake Chat Completions server, and schema.validate_reply."""

from __future__ import annotations

import base64
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np
import pytest

from harness.api import Frame, ReasonerError
from harness.reasoners.openai_compat import PROMPTS_DIR, OpenAIReasoner
from harness.reasoners.schema import validate_reply

KEY = "sk-test-SECRET-1234567890"
GOOD = {"reached": True, "visible": True, "direction": "Left", "evidence": "  R_3: door close  "}
PAYLOAD = {"goal": {"instruction": "go to the door", "completion": "at the door", "target": "blue door"},
           "frames": [2, 3]}


class FakeServer:
    """Serves /chat/completions; each request pops the next scripted action (the last one repeats)."""

    def __init__(self):
        self.script: list = ["good"]
        self.requests: list[dict] = []
        self.lock = threading.Lock()

    def next_action(self, record: dict):
        with self.lock:
            self.requests.append(record)
            return self.script.pop(0) if len(self.script) > 1 else self.script[0]


def _envelope(content: str) -> bytes:
    return json.dumps({"choices": [{"message": {"role": "assistant", "content": content}}],
                       "usage": {"prompt_tokens": 100, "completion_tokens": 20}}).encode()


def _make_handler(fake: FakeServer):
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # keep pytest output clean
            pass

        def do_POST(self):
            body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            action = fake.next_action({"path": self.path, "headers": dict(self.headers), "body": body})
            status, payload = 200, None
            if action == "good":
                payload = _envelope(json.dumps(GOOD))
            elif action == "task":
                payload = _envelope(json.dumps({"complete": False, "evidence": "far"}))
            elif action == "fenced":
                payload = _envelope("Sure:\n```json\n" + json.dumps(GOOD) + "\n```")
            elif action == "malformed":
                payload = _envelope("{not json")
            elif action == "schema":
                payload = _envelope(json.dumps({"reached": "yes", "visible": True, "direction": "up"}))
            elif action == "slow":
                time.sleep(1.0)
                payload = _envelope(json.dumps(GOOD))
            elif action == "500":
                status, payload = 500, b'{"error": "boom"}'
            elif action == "echo500":  # a proxy error page that echoes the request headers
                status, payload = 500, json.dumps(dict(self.headers)).encode()
            elif action == "401":
                status, payload = 401, b'{"error": "bad key"}'
            try:
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(payload)))
                self.end_headers()
                self.wfile.write(payload)
            except (BrokenPipeError, ConnectionResetError):  # the client gave up on a slow reply
                pass

    return Handler


@pytest.fixture
def server(monkeypatch):
    for var in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):  # urllib would route 127.0.0.1 there
        monkeypatch.delenv(var, raising=False)
    fake = FakeServer()
    httpd = ThreadingHTTPServer(("127.0.0.1", 0), _make_handler(fake))
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    fake.url = f"http://127.0.0.1:{httpd.server_address[1]}/v1"
    yield fake
    httpd.shutdown()
    httpd.server_close()


def _client(server, **kw) -> OpenAIReasoner:
    kw = {"api_key": KEY, "timeout_s": 2.0, "retries": 2, "image_size": 64, "backoff_s": 0.01, **kw}
    return OpenAIReasoner(server.url, "fake-model", **kw)


def _frames(n=2) -> list[Frame]:
    rng = np.random.default_rng(0)
    return [Frame(request_id=i + 2, time=1.5 * i, rgb=rng.integers(0, 255, (24, 32, 3), dtype=np.uint8),
                  depth=np.ones((24, 32), np.float32), segmentation=np.full((24, 32), -1, np.int16))
            for i in range(n)]


# --- OpenAIReasoner -------------------------------------------------------------------------------

def test_good_reply_is_normalised_and_request_well_formed(server):
    client = _client(server)
    reply = client.answer("goal_status", PAYLOAD, _frames(2))
    assert reply == {"reached": True, "visible": True, "direction": "left", "evidence": "R_3: door close"}

    (req,) = server.requests
    assert req["path"] == "/v1/chat/completions"
    assert req["headers"]["Authorization"] == f"Bearer {KEY}"
    body = req["body"]
    assert body["temperature"] == 0 and body["model"] == "fake-model"
    assert body["response_format"] == {"type": "json_object"}
    system, user = body["messages"]
    assert system["role"] == "system"
    assert system["content"] == (PROMPTS_DIR / "navigation" / "goal_status.md").read_text(encoding="utf-8")
    texts = [p["text"] for p in user["content"] if p["type"] == "text"]
    assert json.loads(texts[0]) == PAYLOAD
    assert any("R_3" in t for t in texts)
    images = [p for p in user["content"] if p["type"] == "image_url"]
    assert len(images) == 2
    for part in images:
        url = part["image_url"]["url"]
        assert url.startswith("data:image/jpeg;base64,")
        img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (48, 64, 3)  # 24x32 scaled so the longer side is image_size=64
    assert client.usage == {"prompt_tokens": 100, "completion_tokens": 20, "requests": 1, "failures": 0}


def test_no_authorization_header_without_key(server):
    server.script = ["task"]
    _client(server, api_key=None).answer("task_status", {"remaining": [], "frames": []}, [])
    assert "Authorization" not in server.requests[0]["headers"]


def test_fenced_reply_is_accepted(server):
    server.script = ["fenced"]
    assert _client(server).answer("goal_status", PAYLOAD, [])["direction"] == "left"


@pytest.mark.parametrize("first", ["malformed", "schema", "500"])
def test_transient_failure_then_good_succeeds(server, first):
    server.script = [first, "good"]
    client = _client(server)
    assert client.answer("goal_status", PAYLOAD, _frames(1))["reached"] is True
    assert client.usage["requests"] == 2 and client.usage["failures"] == 1


def test_persistent_malformed_raises_naming_kind(server):
    server.script = ["malformed"]
    client = _client(server, retries=2)
    with pytest.raises(ReasonerError, match=r"goal_status.*3 attempt"):
        client.answer("goal_status", PAYLOAD, [])
    assert client.usage["requests"] == 3 and client.usage["failures"] == 3


def test_persistent_schema_failure_names_field(server):
    server.script = ["schema"]
    with pytest.raises(ReasonerError, match="direction"):
        _client(server, retries=1).answer("goal_status", PAYLOAD, [])


def test_timeout_raises_within_bounded_time(server):
    server.script = ["slow"]
    client = _client(server, timeout_s=0.2, retries=1)
    start = time.monotonic()
    with pytest.raises(ReasonerError, match=r"goal_status.*2 attempt.*timeout"):
        client.answer("goal_status", PAYLOAD, [])
    assert time.monotonic() - start < 1.5


def test_client_error_is_not_retried(server):
    server.script = ["401"]
    client = _client(server, retries=3)
    with pytest.raises(ReasonerError, match="HTTP 401"):
        client.answer("plan", {"instruction": "x"}, [])
    assert client.usage["requests"] == 1


def test_connection_refused_raises(server):
    client = OpenAIReasoner("http://127.0.0.1:1", "m", timeout_s=0.5, retries=1, backoff_s=0.01)
    with pytest.raises(ReasonerError, match="connection error"):
        client.answer("plan", {"instruction": "x"}, [])


def test_concurrent_answers_add_up(server):
    client = _client(server)
    with ThreadPoolExecutor(8) as pool:
        replies = list(pool.map(lambda _: client.answer("goal_status", PAYLOAD, _frames(1)), range(8)))
    assert all(r["reached"] is True for r in replies)
    assert client.usage == {"prompt_tokens": 800, "completion_tokens": 160, "requests": 8, "failures": 0}


def test_key_never_leaks(server):
    server.script = ["echo500"]
    client = _client(server, retries=1)
    with pytest.raises(ReasonerError) as info:
        client.answer("goal_status", PAYLOAD, [])
    assert KEY not in str(info.value) and KEY not in repr(info.value)
    assert KEY not in repr(client) and KEY not in str(client)
    assert "fake-model" in repr(client) and server.url in repr(client)


def test_unknown_kind_rejected_before_any_request(server):
    with pytest.raises(ValueError, match="plan"):
        _client(server).answer("dance", {}, [])
    assert server.requests == []


# --- schema.validate_reply -----------------------------------------------------------------------

GOAL = {"instruction": " go to door ", "completion": "at door", "target": "blue door", "extra": 1}


def test_validate_good_replies():
    assert validate_reply("plan", {"goals": [GOAL]}) == {
        "goals": [{"instruction": "go to door", "completion": "at door", "target": "blue door"}]}
    assert validate_reply("task_status", {"complete": False}) == {"complete": False, "evidence": ""}
    long = validate_reply("task_status", {"complete": True, "evidence": "x" * 5000})
    assert len(long["evidence"]) == 1000
    reply = validate_reply("goal_status", {"reached": False, "visible": False, "direction": "unknown",
                                           "evidence": "none"})
    assert reply["direction"] == "unknown"


@pytest.mark.parametrize("kind,reply,field", [
    ("plan", {}, "goals"),
    ("plan", {"goals": []}, "goals"),
    ("plan", {"goals": ["go"]}, r"goals\[0\]"),
    ("plan", {"goals": [{**GOAL, "target": ""}]}, r"goals\[0\]\.target"),
    ("plan", {"goals": [GOAL, {**GOAL, "completion": 3}]}, r"goals\[1\]\.completion"),
    ("plan", {"goals": [{"completion": "c", "target": "t"}]}, r"goals\[0\]\.instruction"),
    ("goal_status", {**GOOD, "reached": "true"}, "reached"),
    ("goal_status", {**GOOD, "visible": None}, "visible"),
    ("goal_status", {**GOOD, "direction": "up"}, "direction"),
    ("goal_status", {**GOOD, "evidence": 5}, "evidence"),
    ("task_status", {"evidence": "x"}, "complete"),
    ("task_status", [1], "JSON object"),
])
def test_validate_bad_replies_name_the_field(kind, reply, field):
    with pytest.raises(ValueError, match=field):
        validate_reply(kind, reply)


def test_validate_unknown_kind_lists_known():
    with pytest.raises(ValueError, match="plan, goal_status, task_status"):
        validate_reply("dance", {})
