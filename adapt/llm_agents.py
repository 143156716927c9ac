"""``--agents llm``: every adaptation role through an OpenAI-compatible Chat Completions endpoint.

Each role is a fresh conversation (its own context) with its system prompt: the world's description
(adapt/prompts/<world>/world.md, the World's ``agent_prompts``) followed by the role's own
(adapt/prompts/<role>.md, or the world folder's file of that name where it has one);
replies are JSON, checked against the role's shape (adapt.llm_schema) by the shared client
(harness.llm.ChatClient): a bad reply is retried within the budget, and a call that still fails is
recorded (``failures``, calls.jsonl) and the role abstains for that step, with the reason in
``last_abstain``. The spend cap (``max_tokens_total``) is checked before every call. The API key
lives only in this process: it is never written to a file, a log or a candidate's environment.
"""

from __future__ import annotations

import json
from pathlib import Path

from adapt import llm_schema
from adapt.analysis import analyse
from adapt.assess import verdict
from harness.llm import CallLog, ChatClient, LLMCallError

PROMPTS = Path(__file__).parent / "prompts"
USER_CHARS = 60_000  # the user message is cut to this; a cut JSON is still text the model can read


ROLES = ("analysis", "revision", "assessment", "shared")


def agent_prompts_dir(world: str | Path) -> Path:
    """The folder of a world's agent prompts: a name under adapt/prompts/, or a path."""
    folder = Path(world) if Path(world).is_absolute() or "/" in str(world) else PROMPTS / str(world)
    if not (folder / "world.md").is_file():
        known = sorted(p.name for p in PROMPTS.iterdir() if (p / "world.md").is_file())
        raise ValueError(f"no adaptation-agent prompts for world {str(world)!r} ({folder}/world.md); known: "
                         f"{', '.join(known)} (a World names its folder in agent_prompts)")
    return folder


def system_prompts(world: str | Path) -> dict:
    """role -> system prompt of that world: its world.md, then the role's prompt."""
    folder = agent_prompts_dir(world)
    intro = (folder / "world.md").read_text().strip()
    return {r: intro + "\n\n" + ((folder / f"{r}.md") if (folder / f"{r}.md").is_file()
                                  else PROMPTS / f"{r}.md").read_text().strip() + "\n" for r in ROLES}


class LLMAgents:
    name = "llm"

    def __init__(self, acfg, reasoner, base_url, model, api_key, max_tokens_total=2_000_000,
                 calls_path: Path | str | None = None, timeout_s: float = 120.0, retries: int = 2,
                 backoff_s: float = 0.5, max_tokens: int = 4096, prompts: str | Path = "navigation", **kw):
        self.acfg, self.reasoner = acfg, reasoner
        self.prompts = system_prompts(prompts)  # read now: a missing prompt fails before any call
        self.chat = ChatClient(base_url, model, api_key, timeout_s=timeout_s, retries=retries, backoff_s=backoff_s,
                               max_tokens=max_tokens, max_tokens_total=max_tokens_total,
                               log=CallLog(calls_path), **kw)
        self.failures: list[str] = []
        self.last_abstain = ""  # why the latest revise() returned None
        self._shared: list[dict] = []  # --shared-context: one conversation across roles

    def set_call_log(self, path: Path | str | None) -> None:
        self.chat.log = CallLog(path)

    def _call(self, role: str, payload: dict, validate):
        user = {"role": "user", "content": json.dumps({"role": role, **payload}, default=str)[:USER_CHARS]}
        shared = self.acfg.shared_context or self.acfg.single_agent
        if shared:
            messages = [{"role": "system", "content": self.prompts["shared"]}] + self._shared + [user]
        else:
            messages = [{"role": "system", "content": self.prompts[role]}, user]
        try:
            reply = self.chat.complete(role, messages, validate)
        except LLMCallError as e:
            self.failures.append(f"{role}: {e}")
            return None, str(e)
        if shared:
            self._shared += [user, {"role": "assistant", "content": json.dumps(reply)}]
        return reply, ""

    def analyse(self, evidence_dir, tried, memory):
        facts = analyse(evidence_dir, tried, memory)  # the measured events feed the agent
        failed = [r for r in facts["rollouts"] if r["signature"]][:12]
        reply, why = self._call("analysis", {"failed_rollouts": failed, "tried_revisions": sorted(tried),
                                             "memory": memory.lessons(facts["signature"]) if memory else []},
                                lambda r: llm_schema.analysis(r, facts["signature"]))
        if reply is None:
            return {**facts, "hypotheses": [], "events": [], "analysis_failed": why}
        return {**facts, "hypotheses": reply["hypotheses"], "events": reply["events"]}

    def revise(self, source: str, analysis: dict, parent: dict):
        hyps = analysis["hypotheses"][:6]
        if not hyps:
            self.last_abstain = (f"no hypotheses: {analysis['analysis_failed']}" if analysis.get("analysis_failed")
                                 else "the analysis agent proposed no hypotheses")
            return None
        from harness.mechanisms import describe
        reply, why = self._call("revision", {"source": source, "hypotheses": hyps, "mechanism_units": describe()},
                                lambda r: llm_schema.revision(r, source, len(hyps)))
        if reply is None or reply["abstain"]:
            self.last_abstain = why or f"the model abstained: {reply['reason'] or 'no reason given'}"
            return None
        self.last_abstain = ""
        h = hyps[reply["hypothesis_index"]]
        return {"revision": f"{h['revision']}#{parent['index']}", "edits": reply["edits"],
                "hypothesis": {**h, "tag": reply["tag"]}, "predicted_effect": reply["predicted_effect"]}

    def judge(self, cmp: dict, node: dict) -> str:
        measured = verdict(cmp)
        reply, _ = self._call("assessment", {"hypothesis": node["hypothesis"], "predicted_effect": node["predicted_effect"],
                                             "comparison": {k: v for k, v in cmp.items() if k != "rows"}},
                              llm_schema.assessment)
        if measured == "untested" and not (self.acfg.shared_context or self.acfg.single_agent):
            return "untested"  # the gate: no attribution, no change in support
        judged = (reply or {}).get("targeted_effect")
        if judged in ("improved", "worsened"):
            return "supported" if judged == "improved" else "falsified"
        return measured
