"""The learned Go2 locomotion policy as the rollout engine calls it: pure JAX, stateless.

``Go2Policy.ctrl(cmd [B, 2] (vx, yaw rate), qpos [B, 19], qvel [B, 18]) -> ctrl [B, 12]``, like
``executors.locomotion.Go2Stance``. The observation is ``envs_mjx.go2.proprio.policy_obs`` with
vy = 0 and no noise; the network is the PPO actor's MLP (swish) with brax's observation
normaliser folded in, and the action is the mean of the tanh-Gaussian (tanh of the location).
It was trained without the last action in its observation, so it keeps no state.

Parameters are a msgpack file (numpy arrays) with a JSON sidecar holding its training record and
sha256 digest; both ship in ``executors/locomotion/params/``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from envs_mjx.go2.proprio import policy_obs

PARAMS_DIR = Path(__file__).resolve().parent / "params"
DEFAULT_PARAMS = PARAMS_DIR / "go2_joystick.msgpack"


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def save_params(path: Path, params: dict, meta: dict) -> dict:
    """Write params ({"obs_mean", "obs_std", "layers": [{"kernel", "bias"}, ...]}, numpy) and the
    sidecar JSON (meta + digest). Returns the sidecar."""
    from flax import serialization
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tree = {"obs_mean": np.asarray(params["obs_mean"], np.float32),
            "obs_std": np.asarray(params["obs_std"], np.float32),
            "layers": {str(i): {"kernel": np.asarray(l["kernel"], np.float32), "bias": np.asarray(l["bias"], np.float32)}
                       for i, l in enumerate(params["layers"])}}
    path.write_bytes(serialization.msgpack_serialize(tree))
    meta = {**meta, "params_file": path.name, "sha256": sha256(path)}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=str))
    return meta


def load_params(path: Path = DEFAULT_PARAMS) -> tuple[dict, dict]:
    """(params, sidecar); the digest is checked against the sidecar."""
    from flax import serialization
    path = Path(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    digest = sha256(path)
    if meta.get("sha256") not in (None, digest):
        raise ValueError(f"{path}: sha256 {digest} does not match its sidecar ({meta['sha256']})")
    tree = serialization.msgpack_restore(path.read_bytes())
    layers = [tree["layers"][str(i)] for i in range(len(tree["layers"]))]
    return {"obs_mean": tree["obs_mean"], "obs_std": tree["obs_std"], "layers": layers}, meta


def from_brax(normalizer_params, policy_params, obs_key: str = "state") -> dict:
    """The actor's arrays out of brax PPO's (normaliser state, policy params)."""
    mean, std = normalizer_params.mean, normalizer_params.std
    if isinstance(mean, dict):
        mean, std = mean[obs_key], std[obs_key]
    p = policy_params["params"]
    names = sorted(p, key=lambda n: int(n.split("_")[-1]))
    return {"obs_mean": np.asarray(mean), "obs_std": np.asarray(std),
            "layers": [{"kernel": np.asarray(p[n]["kernel"]), "bias": np.asarray(p[n]["bias"])} for n in names]}


def mlp_action(params: dict, obs):
    """Deterministic action in [-1, 1] [..., 12] of observations [..., n]."""
    x = (obs - params["obs_mean"]) / params["obs_std"]
    layers = params["layers"]
    for i, layer in enumerate(layers):
        x = x @ layer["kernel"] + layer["bias"]
        if i < len(layers) - 1:
            x = jax.nn.swish(x)
    loc = x[..., : x.shape[-1] // 2]
    return jnp.tanh(loc)


class Go2Policy:
    """``name`` carries the params digest: the rollout engine caches compiled programs by name."""

    def __init__(self, params_path: Path | str = DEFAULT_PARAMS):
        params, meta = load_params(Path(params_path))
        if meta["env"]["obs_last_action"]:
            raise ValueError("this policy needs its last action: Go2Policy is stateless")
        self.meta = meta
        self.digest = meta["sha256"]
        self.name = f"go2-ppo@{self.digest[:12]}"
        self.params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float32), params)
        robot = meta["robot"]
        self.home_qpos = jnp.asarray(robot["home_qpos"], jnp.float32)
        self.home_ctrl = jnp.asarray(robot["home_ctrl"], jnp.float32)
        self.ctrl_lo = jnp.asarray(robot["ctrl_lo"], jnp.float32)
        self.ctrl_hi = jnp.asarray(robot["ctrl_hi"], jnp.float32)
        self.action_scale = float(meta["env"]["action_scale"])

    def ctrl(self, cmd, qpos, qvel):
        cmd = jnp.asarray(cmd, jnp.float32)
        cmd3 = jnp.stack([cmd[..., 0], jnp.zeros_like(cmd[..., 0]), cmd[..., 1]], axis=-1)
        obs = policy_obs(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), cmd3, self.home_qpos)
        a = mlp_action(self.params, obs)
        return jnp.clip(self.home_ctrl + self.action_scale * a, self.ctrl_lo, self.ctrl_hi)
