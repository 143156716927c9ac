"""Serve a policy over openpi's websocket policy-server protocol (executors.openpi_remote speaks it;
so does openpi-client's ``WebsocketClientPolicy``, unmodified).

    python -m executors.serve --policy navila-tiny-pixels --port 8000      # 127.0.0.1 by default
    python -m adahvla_jax.evaluate --suite navila-lh --executor openpi-remote --checkpoint ws://127.0.0.1:8000

``--policy``: one of the project's pixel heads (``navila-tiny-pixels``, ``arena-tiny-pixels``) or any
"module:attr" factory returning an interface-v2 policy (``tokenize`` + batched ``infer``, jitted
here at batch 1, the prompt tokenized on this side as openpi's server does) or an openpi-convention
policy (per-example ``infer``, served as it is). ``--checkpoint`` / ``--image-size`` go to its
factory. The server answers one observation with one ``{"actions": [H, D]}``; an observation it
cannot use gets its error as a text message and the connection closed, as openpi's server does.
Its metadata says the policy's ``name``, ``image_size``, ``replan_every`` and the keys it reads.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import threading
import time
import traceback

import numpy as np

from executors.openpi_remote import msgpack_numpy

SHIPPED = {"navila-tiny-pixels": "executors.vla.pixels:navila", "arena-tiny-pixels": "executors.vla.pixels:arena"}


def load_policy(spec: str, checkpoint: str = "", image_size: int = 0):
    target = SHIPPED.get(spec, spec)
    if ":" not in target:
        raise ValueError(f"unknown policy {spec!r}; give one of {', '.join(SHIPPED)} or module:attr")
    mod, attr = target.split(":", 1)
    factory = getattr(importlib.import_module(mod), attr)
    kw = {k: v for k, v in (("checkpoint", checkpoint), ("image_size", image_size)) if v}
    return factory(**kw)


class PerExample:
    """openpi's convention around a policy: one observation in, {"actions": [H, D]} out. An
    interface-v2 policy is jitted at batch 1 with its prompt tokenized here."""

    def __init__(self, policy):
        self.policy = policy
        self.v2 = callable(getattr(policy, "tokenize", None))
        if self.v2:
            import jax
            self._infer = jax.jit(lambda obs: policy.infer(obs)["actions"])
        self.lock = threading.Lock()  # one inference at a time, whatever the number of clients

    def metadata(self) -> dict:
        p = self.policy
        meta = {"name": str(getattr(p, "name", type(p).__name__)), "protocol": "openpi-websocket"}
        if getattr(p, "image_size", None) is not None:
            meta["image_size"] = [int(x) for x in p.image_size]
        if getattr(p, "replan_every", None):
            meta["replan_every"] = int(p.replan_every)
        if getattr(p, "cameras", None):
            meta["keys"] = [f"observation/{c}" for c in p.cameras] + ["observation/state", "prompt"]
        return meta

    def infer(self, obs: dict) -> dict:
        if not isinstance(obs, dict) or not isinstance(obs.get("prompt"), str):
            raise ValueError("an observation is a map with 'prompt' a string (openpi's convention)")
        with self.lock:
            if not self.v2:
                return {"actions": np.asarray(self.policy.infer(obs)["actions"])}
            batch = {k: np.asarray(v)[None] for k, v in obs.items() if k != "prompt"}
            batch["prompt"] = np.asarray(self.policy.tokenize(obs["prompt"]))[None]
            return {"actions": np.asarray(self._infer(batch))[0]}


def make_handler(served: PerExample):
    m = msgpack_numpy()

    def handler(ws):
        packer = m.Packer()
        ws.send(packer.pack(served.metadata()))
        from websockets.exceptions import ConnectionClosed
        while True:
            try:
                msg = ws.recv()
            except ConnectionClosed:
                return
            t0 = time.monotonic()
            try:
                out = served.infer(m.unpackb(msg))
            except Exception:  # noqa: BLE001 - the client gets the error, as openpi's server sends it
                ws.send(traceback.format_exc())
                ws.close(1011, "policy error")
                return
            out["server_timing"] = {"infer_ms": 1000 * (time.monotonic() - t0)}
            ws.send(packer.pack(out))
    return handler


def start(policy, host: str = "127.0.0.1", port: int = 0):
    """A running server (its own thread) for ``policy``; ``.port`` is where it listens; ``.shutdown()``."""
    from websockets.sync.server import serve
    served = policy if isinstance(policy, PerExample) else PerExample(policy)
    server = serve(make_handler(served), host, port, compression=None, max_size=None)
    server.port, server.served = server.socket.getsockname()[1], served
    threading.Thread(target=server.serve_forever, daemon=True, name="openpi-serve").start()
    return server


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="navila-tiny-pixels", help="%(default)s, arena-tiny-pixels or module:attr")
    ap.add_argument("--checkpoint", default="", help="passed to the policy's factory")
    ap.add_argument("--image-size", type=int, default=0, help="passed to the policy's factory")
    ap.add_argument("--host", default="127.0.0.1", help="address to listen on (default %(default)s: this machine only)")
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--max-seconds", type=float, default=0, help="stop after this long (0: until Ctrl-C)")
    args = ap.parse_args(argv)
    try:
        policy = load_policy(args.policy, args.checkpoint, args.image_size)
        server = start(policy, args.host, args.port)
    except (ValueError, ImportError, OSError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"serving {server.served.metadata()['name']} on ws://{args.host}:{server.port}", flush=True)
    try:
        deadline = time.monotonic() + args.max_seconds if args.max_seconds else None
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    server.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
