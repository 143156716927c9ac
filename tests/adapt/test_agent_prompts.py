"""Each world's adaptation agents get that world's prompts: the table top's never say navigation."""

from __future__ import annotations

import pytest

from adahvla_jax.worlds import get_world
from adapt.llm_agents import ROLES, LLMAgents, agent_prompts_dir, system_prompts
from adapt.loop import AdaptConfig
from tests.fake_chat_server import reply, server  # noqa: F401 - the fixture


def test_both_worlds_have_their_own_prompts_for_every_role():
    nav = system_prompts(get_world("navigation").agent_prompts)
    arm = system_prompts(get_world("tabletop").agent_prompts)
    for role in ROLES:
        assert "Go2" in nav[role] and "navigation policy" in nav[role]
        assert "Panda" in arm[role] and "table" in arm[role]
        assert "navigation" not in arm[role].lower() and "panda" not in nav[role].lower()
    assert "stage_undone" in arm["analysis"] and "landmark" in nav["analysis"]


def test_an_unknown_world_folder_is_one_line_naming_the_known():
    with pytest.raises(ValueError, match="known: navigation, tabletop"):
        agent_prompts_dir("underwater")


def test_the_table_tops_agents_send_its_prompt(server):
    server.set(reply({"targeted_effect": "none", "overall": "", "final": "", "reasoning": ""}))
    agents = LLMAgents(AdaptConfig(), None, server.url, "m", None, prompts="tabletop", max_tokens_total=None)
    agents.judge({"n_gated": 0}, {"hypothesis": {}, "predicted_effect": ""})
    system = server.requests[-1]["body"]["messages"][0]["content"]
    assert system.startswith("The world: long-horizon manipulation by a Franka Panda arm")
    assert "assessment agent" in system
