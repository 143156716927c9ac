"""openpi-style policy objects as executors: ``policy.infer(obs) -> {"actions": [B, K, D]}``.

The observation takes openpi's keys (its LIBERO / DROID examples): ``observation/image`` and
``observation/wrist_image`` (uint8 [B, H, W, 3], the world's render cameras), ``observation/state``
(float32 [B, S], the world's proprioception) and ``prompt`` (int32 [B, L], the policy's own
``tokenize`` applied on the host: openpi tokenizes inside its transforms, which a traced program
cannot; here the tokens come in fixed-length and the text never enters the trace). Everything
else is interface v2 (executors.base.Policy, executors.chunked): the policy is pure JAX, batched,
traced inside the segment, its weights in ``params``.

A factory registered by name that returns such an object (it has ``infer`` and no ``act``) is
wrapped by the evaluator for its world; so one line plugs one in:

    register_executor("my-pi0", "my_pkg.policies:MyPolicy")     # MyPolicy(**world keywords)
"""

from __future__ import annotations

from executors.base import PolicyIO
from executors.chunked import ChunkedExecutor

OPENPI_KEYS = {"image": "observation/image", "wrist_image": "observation/wrist_image",
               "state": "observation/state", "prompt": "prompt"}


def is_policy(obj) -> bool:
    """An interface-v2 / openpi-style policy object rather than an Executor."""
    return callable(getattr(obj, "infer", None)) and not callable(getattr(obj, "act", None))


def openpi_executor(policy, io: PolicyIO, name: str | None = None, every_tick: bool = False) -> ChunkedExecutor:
    """The executor running ``policy`` (openpi key names) in a world that gives ``io``
    (``every_tick``: its cameras rendered for every instance every call, executors.chunked)."""
    return ChunkedExecutor(policy, io, OPENPI_KEYS, name=name, every_tick=every_tick)
