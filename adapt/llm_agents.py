"""``--agents llm``: every adaptation role through an OpenAI-compatible Chat Completions endpoint.

Each role is a fresh conversation (its own context) with its system prompt from adapt/prompts/;
replies are JSON. A malformed reply, a timeout or a transport error is retried; a call that still
fails is recorded and the role abstains for that step. Token counts accumulate in ``usage`` and a
spend cap (``max_tokens_total``) stops further calls. The API key lives only in this process: it is
never written to a file, a log or a candidate's environment.
"""

from __future__ import annotations

import json
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

from adapt.analysis import analyse
from adapt.assess import verdict

PROMPTS = Path(__file__).parent / "prompts"


class LLMError(RuntimeError):
    pass


class ChatJSON:
    def __init__(self, base_url: str, model: str, api_key: str | None, timeout_s: float = 120.0,
                 retries: int = 2, backoff_s: float = 0.5, max_tokens_total: int = 2_000_000):
        self.url = base_url.rstrip("/") + "/chat/completions"
        self.model, self._key = model, api_key
        self.timeout_s, self.retries, self.backoff_s = timeout_s, retries, backoff_s
        self.max_tokens_total = max_tokens_total
        self.usage = {"prompt_tokens": 0, "completion_tokens": 0, "requests": 0, "failures": 0}
        self._lock = threading.Lock()

    def __repr__(self):
        return f"ChatJSON(url={self.url!r}, model={self.model!r})"

    def _redact(self, text: str) -> str:
        return text.replace(self._key, "<redacted>") if self._key else text

    def ask(self, messages: list[dict]) -> dict:
        if self.usage["prompt_tokens"] + self.usage["completion_tokens"] >= self.max_tokens_total:
            raise LLMError(f"spend cap of {self.max_tokens_total} tokens reached")
        body = json.dumps({"model": self.model, "messages": messages, "temperature": 0,
                           "response_format": {"type": "json_object"}}).encode()
        headers = {"Content-Type": "application/json"}
        if self._key:
            headers["Authorization"] = f"Bearer {self._key}"
        last = "no attempt"
        for attempt in range(self.retries + 1):
            if attempt:
                time.sleep(min(self.backoff_s * 2 ** (attempt - 1), 2.0))
            with self._lock:
                self.usage["requests"] += 1
            try:
                req = urllib.request.Request(self.url, data=body, headers=headers, method="POST")
                with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                    doc = json.loads(resp.read())
                usage = doc.get("usage") or {}
                with self._lock:
                    self.usage["prompt_tokens"] += int(usage.get("prompt_tokens", 0))
                    self.usage["completion_tokens"] += int(usage.get("completion_tokens", 0))
                content = doc["choices"][0]["message"]["content"].strip()
                if content.startswith("```"):
                    content = content.strip("`").removeprefix("json").strip()
                reply = json.loads(content)
                if not isinstance(reply, dict):
                    raise ValueError("reply is not a JSON object")
                return reply
            except (urllib.error.URLError, TimeoutError, OSError, ValueError, KeyError, IndexError) as e:
                last = self._redact(f"{type(e).__name__}: {e}")
                with self._lock:
                    self.usage["failures"] += 1
        raise LLMError(f"no valid reply after {self.retries + 1} attempts: {last}")


def _system(role: str) -> str:
    return (PROMPTS / f"{role}.md").read_text()


class LLMAgents:
    name = "llm"

    def __init__(self, acfg, reasoner, base_url, model, api_key, max_tokens_total=2_000_000, **kw):
        self.acfg, self.reasoner = acfg, reasoner
        self.chat = ChatJSON(base_url, model, api_key, max_tokens_total=max_tokens_total, **kw)
        self.failures: list[str] = []
        self._shared: list[dict] = []  # --shared-context: one conversation across roles

    def _call(self, role: str, payload: dict) -> dict | None:
        user = {"role": "user", "content": json.dumps({"role": role, **payload})[:60_000]}
        if self.acfg.shared_context or self.acfg.single_agent:
            messages = [{"role": "system", "content": _system("shared")}] + self._shared + [user]
        else:
            messages = [{"role": "system", "content": _system(role)}, user]
        try:
            reply = self.chat.ask(messages)
        except LLMError as e:
            self.failures.append(f"{role}: {e}")
            return None
        if self.acfg.shared_context or self.acfg.single_agent:
            self._shared += [user, {"role": "assistant", "content": json.dumps(reply)}]
        return reply

    def analyse(self, evidence_dir, tried, memory):
        facts = analyse(evidence_dir, tried, memory)  # the measured events feed the agent
        failed = [r for r in facts["rollouts"] if r["signature"]][:12]
        reply = self._call("analysis", {"failed_rollouts": failed, "tried_revisions": sorted(tried),
                                        "memory": memory.lessons(facts["signature"]) if memory else []})
        hyps = []
        for h in (reply or {}).get("hypotheses", []):
            if isinstance(h, dict) and isinstance(h.get("hypothesis"), str):
                hyps.append({"revision": str(h.get("name", "llm"))[:60], "signature": str(h.get("signature", facts["signature"])),
                             "mechanism": str(h.get("mechanism", "")), "hypothesis": h["hypothesis"][:1000],
                             "evidence": h.get("evidence", [])[:10], "expected_effect": str(h.get("expected_effect", "")),
                             "indicator": str(h.get("indicator", "")), "falsifier": str(h.get("falsifier", ""))})
        return {**facts, "hypotheses": hyps, "events": (reply or {}).get("events", [])}

    def revise(self, source: str, analysis: dict, parent: dict):
        if not analysis["hypotheses"]:
            return None
        reply = self._call("revision", {"source": source, "hypotheses": analysis["hypotheses"][:6]})
        if not reply or reply.get("abstain"):
            return None
        edits = reply.get("edits")
        tag = reply.get("tag")
        k = reply.get("hypothesis_index", 0)
        if (not isinstance(edits, list) or not all(isinstance(e, dict) and isinstance(e.get("old"), str)
                                                   and isinstance(e.get("new"), str) for e in edits)
                or not isinstance(tag, str) or not isinstance(k, int) or not 0 <= k < len(analysis["hypotheses"])):
            self.failures.append("revision: malformed edits/tag/hypothesis_index")
            return None
        h = analysis["hypotheses"][k]
        name = f"{h['revision']}#{parent['index']}"
        return {"revision": name, "edits": [[e["old"], e["new"]] for e in edits],
                "hypothesis": {**h, "tag": tag}, "predicted_effect": str(reply.get("predicted_effect", ""))}

    def judge(self, cmp: dict, node: dict) -> str:
        measured = verdict(cmp)
        reply = self._call("assessment", {"hypothesis": node["hypothesis"], "predicted_effect": node["predicted_effect"],
                                          "comparison": {k: v for k, v in cmp.items() if k != "rows"}})
        if measured == "untested" and not (self.acfg.shared_context or self.acfg.single_agent):
            return "untested"  # the gate: no attribution, no change in support
        judged = (reply or {}).get("targeted_effect")
        if judged in ("improved", "worsened"):
            return "supported" if judged == "improved" else "falsified"
        return measured
