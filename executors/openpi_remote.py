"""``--executor openpi-remote --checkpoint ws://HOST:PORT``: a policy served over openpi's websocket
protocol (openpi's ``serve_policy.py``, ``python -m executors.serve``, a NaVILA server behind it).

The address goes in ``--checkpoint``: for a remote policy the server is where the weights are, and
``--checkpoint`` is how the evaluator hands an executor where its weights are (adahvla_jax.heads),
recorded in results.json's config; no new flag. Options ride on the address's query:
``ws://127.0.0.1:8000?timeout=30&connect_timeout=10`` (seconds per reply / to connect).

The protocol, as openpi defines it: on connect the server sends its metadata (a msgpack map); then
each binary message from the client is one observation (msgpack-numpy,
``openpi_client.msgpack_numpy``: the serializer is openpi-client's own) and the server answers each
with one binary message ``{"actions": [H, D], ...}``, or a text message holding its error and then
closes. At each replanning step the observations of every instance that replans are sent back to
back on one connection and their replies read in order (pipelined: one round trip's latency per
step, not per instance). Each reply has a timeout; a reply that is an error, times out or never
comes (the server is gone) fails the instances still waiting in that call, with the reason; the
connection is dropped and opened again at the next call, so a server that comes back is used again.
"""

from __future__ import annotations

import inspect
from urllib.parse import parse_qs, urlsplit, urlunsplit

import numpy as np

DEFAULT_TIMEOUT = 30.0
DEFAULT_CONNECT_TIMEOUT = 10.0


def msgpack_numpy():
    try:
        from openpi_client import msgpack_numpy as m
    except ImportError:
        raise ImportError("the openpi protocol needs openpi-client's serializer: pip install websockets && "
                          "pip install --no-deps openpi-client==0.1.2 (it pins numpy<2, which jax cannot share; "
                          "its code runs on numpy 2)") from None
    return m


def parse_address(address: str) -> tuple[str, dict]:
    """(ws URI without the query, options) of ``ws://host:port?timeout=..`` (or ``host:port``)."""
    if "://" not in address:
        address = "ws://" + address
    u = urlsplit(address)
    if u.scheme not in ("ws", "wss") or not u.hostname or u.port is None:
        raise ValueError(f"openpi-remote: {address!r} is not a policy server address; give ws://HOST:PORT "
                         "(with --checkpoint)")
    opts = {}
    for k, v in parse_qs(u.query).items():
        if k not in ("timeout", "connect_timeout"):
            raise ValueError(f"openpi-remote: unknown option {k!r} in {address!r}; known: timeout, connect_timeout")
        try:
            opts[k] = float(v[-1])
        except ValueError:
            raise ValueError(f"openpi-remote: {k}={v[-1]!r} is not a number of seconds") from None
        if opts[k] <= 0:
            raise ValueError(f"openpi-remote: {k} must be positive, got {opts[k]}")
    return urlunsplit((u.scheme, u.netloc, u.path, "", "")), opts


class ServerError(RuntimeError):
    pass


class RemotePolicy:
    """openpi's policy convention over the wire: ``infer(obs) -> {"actions": [H, D]}`` per example,
    and ``infer_many(list of obs) -> list of [H, D] arrays or exceptions`` (pipelined)."""

    def __init__(self, address: str, image_size=None):
        self.uri, opts = parse_address(address)
        self.timeout = opts.get("timeout", DEFAULT_TIMEOUT)
        self.connect_timeout = opts.get("connect_timeout", DEFAULT_CONNECT_TIMEOUT)
        self._m = msgpack_numpy()
        self._ws = None
        self.metadata = self._connect()  # a server that is not there is an error at load, one line
        self.name = f"openpi-remote@{self.uri}"
        meta = self.metadata if isinstance(self.metadata, dict) else {}
        size = image_size or meta.get("image_size")
        if size:  # the server's own preprocessing size, unless --image-size says otherwise
            self.image_size = (int(size), int(size)) if np.isscalar(size) else tuple(int(x) for x in size)
        keys = meta.get("keys")
        if keys:  # the cameras the served policy reads (default: every camera the world has)
            self.cameras = tuple(k.split("/", 1)[1] for k in keys
                                 if k.startswith("observation/") and k != "observation/state")
        if meta.get("replan_every"):
            self.replan_every = int(meta["replan_every"])

    def describe(self) -> dict:
        return {"server": self.uri, "metadata": {k: v for k, v in (self.metadata or {}).items()
                                                 if isinstance(v, (str, int, float, bool, list))},
                "timeout_s": self.timeout}

    def _connect(self):
        import websockets.sync.client as wsc
        try:
            # legacy=True: a plain connection object, not a context manager (websockets >= 16 asks)
            extra = {"legacy": True} if "legacy" in inspect.signature(wsc.connect).parameters else {}
            self._ws = wsc.connect(self.uri, compression=None, max_size=None, open_timeout=self.connect_timeout,
                                   proxy=None, **extra)
            return self._m.unpackb(self._ws.recv(timeout=self.connect_timeout))
        except Exception as e:  # noqa: BLE001 - refused, unreachable, timed out, not a policy server
            self._drop()
            raise ServerError(f"no openpi policy server at {self.uri}: {type(e).__name__}: {e}") from None

    def _drop(self):
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 - it is being dropped because it is broken
                pass
        self._ws = None

    def infer(self, obs: dict) -> dict:
        out = self.infer_many([obs])[0]
        if isinstance(out, BaseException):
            raise out
        return {"actions": out}

    def infer_many(self, observations: list[dict]) -> list:
        """Each observation's chunk [H, D], or the exception that fails its instance. The reply
        awaited when the server errs (it then closes), is late or the connection drops fails that
        observation only; the rest are sent again on a new connection. A server that cannot be
        reached fails all that remain."""
        results: list = [None] * len(observations)
        todo = list(range(len(observations)))
        for _ in range(len(observations) + 2):  # every round answers or fails one at least, or reconnects
            if not todo:
                break
            try:
                if self._ws is None:
                    self._connect()
            except ServerError as e:
                for i in todo:
                    results[i] = e
                return results
            self._pipeline(observations, todo, results)
            todo = [i for i in todo if results[i] is None]
        for i in todo:
            results[i] = ServerError(f"openpi policy server at {self.uri} keeps dropping the connection")
        return results

    def _pipeline(self, observations, todo, results) -> None:
        """Send ``todo`` back to back, read the replies in order into ``results``; on a fault, the
        awaited reply's observation gets the error and the connection is dropped."""
        packer = self._m.Packer()
        try:
            for i in todo:
                self._ws.send(packer.pack(observations[i]))
        except Exception:  # noqa: BLE001 - closed while sending (after another's error): replies may still be read
            pass
        for i in todo:
            try:
                try:
                    reply = self._ws.recv(timeout=self.timeout)
                except TimeoutError:
                    raise ServerError(f"openpi policy server at {self.uri}: no reply within "
                                      f"{self.timeout:g} s") from None
                if isinstance(reply, str):
                    lines = reply.strip().splitlines() or ["(empty)"]
                    raise ServerError(f"openpi policy server at {self.uri} failed: {lines[-1]}"[:300])
                out = self._m.unpackb(reply)
                if not isinstance(out, dict) or "actions" not in out:
                    raise ServerError(f"openpi policy server at {self.uri} sent {type(out).__name__} without 'actions'")
                results[i] = np.asarray(out["actions"])
            except ServerError as e:
                results[i] = e
                break
            except Exception as e:  # noqa: BLE001 - the connection went away (closed, reset)
                results[i] = ServerError(f"openpi policy server at {self.uri} is gone: {type(e).__name__}: {e}"[:300])
                break
        else:
            return
        self._drop()

    def close(self):
        self._drop()


def make(checkpoint: str = "", image_size: int | None = None):
    """The registered factory: the server's address comes as ``--checkpoint``."""
    if not checkpoint:
        raise ValueError("openpi-remote needs the policy server's address: --checkpoint ws://HOST:PORT "
                         "(e.g. one started with `python -m executors.serve`)")
    try:
        return RemotePolicy(checkpoint, image_size=image_size)
    except ServerError as e:
        raise ValueError(str(e)) from None
