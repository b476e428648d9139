"""ONNX export of a learned policy: raw observation in, the vehicle's command out, one graph.

The graph reproduces the JAX path op for op (`policies.learned.LearnedPolicy.act` with a
deterministic actor, then `sim.commands.action_to_ctbr`):

    y = clip((obs − mean) / sqrt(var + 1e-8), −obs_clip, obs_clip)     policies.normalize.normalize
    h = act(LN?(h W_k + b_k))   for every hidden layer                  policies.networks.MLP
    a = (h W + b) + hover_action                                        actor mean + offset
    action = clip(nan→0 (a), −1, 1)                                     sim.commands.clip_action
    ctbr = [T_min + 0.5 (action_0 + 1)(T_max − T_min), action_1:3 · ω_max]   action_to_ctbr

Inputs: `obs` (N, obs_dim) float32. Outputs: `action` (N, 4), the clipped normalized action
(what the environment keeps in the command history), and `ctbr` (N, 4): mass-normalized
thrust T (m/s²) and body rates ω (rad/s) in FLU. The metadata (`agilepe.*` keys) carries
what a runtime needs to rebuild the observation and check the command limits.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from agilepe.config import to_dict
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies import normalize as N
from agilepe.policies.networks import NetworkConfig
from agilepe.rl.config import PPOConfig
from agilepe.sim.commands import hover_action

FORMAT = "1"
"""Version of the metadata layout below."""
OPSET = 17
IR_VERSION = 8
"""IR 8 / opset 17: loadable by onnxruntime ≥ 1.12 (what JetPack images ship)."""


class ExportError(RuntimeError):
    """The policy cannot be exported (unknown activation, missing parameters, bad target)."""


def config_hash(cfg) -> str:
    """SHA-256 of a config's canonical JSON: the same config gives the same hash anywhere."""
    text = json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class _Graph:
    """A small builder: constants and nodes with fresh names."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._n = 0

    def name(self, hint: str) -> str:
        self._n += 1
        return f"{hint}_{self._n}"

    def const(self, value, hint: str, dtype=np.float32) -> str:
        name = self.name(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, op_type: str, inputs: list[str], hint: str | None = None, **attrs) -> str:
        out = self.name(hint or op_type.lower())
        self.nodes.append(helper.make_node(op_type, inputs, [out], **attrs))
        return out


def _activation(g: _Graph, x: str, kind: str) -> str:
    if kind == "tanh":
        return g.op("Tanh", [x])
    if kind == "relu":
        return g.op("Relu", [x])
    if kind == "elu":
        return g.op("Elu", [x], alpha=1.0)
    if kind == "silu":  # jax.nn.silu(x) = x · sigmoid(x)
        return g.op("Mul", [x, g.op("Sigmoid", [x])])
    raise ExportError(f"activation {kind!r} has no ONNX translation here")


def _layer_norm(g: _Graph, x: str, p: dict) -> str:
    """flax.linen.LayerNorm (ε = 1e-6, fast variance) as elementary ops."""
    mu = g.op("ReduceMean", [x], axes=[-1], keepdims=1)
    mu2 = g.op("ReduceMean", [g.op("Mul", [x, x])], axes=[-1], keepdims=1)
    var = g.op("Max", [g.op("Sub", [mu2, g.op("Mul", [mu, mu])]), g.const(0.0, "zero")])
    inv = g.op("Reciprocal", [g.op("Sqrt", [g.op("Add", [var, g.const(1e-6, "ln_eps")])])])
    mul = g.op("Mul", [inv, g.const(p["scale"], "ln_scale")])
    y = g.op("Mul", [g.op("Sub", [x, mu]), mul])
    return g.op("Add", [y, g.const(p["bias"], "ln_bias")])


def _dense(g: _Graph, x: str, p: dict, hint: str) -> str:
    y = g.op("MatMul", [x, g.const(p["kernel"], f"{hint}_kernel")])
    return g.op("Add", [y, g.const(p["bias"], f"{hint}_bias")], hint=hint)


def build_graph(
    params: dict, net: NetworkConfig, ppo: PPOConfig, env_cfg: EnvConfig, metadata: dict[str, str]
) -> onnx.ModelProto:
    """The ONNX model of the deterministic policy `params` ({"actor", "obs_stats"})."""
    actor = _numpy_tree(params["actor"])
    sim_cfg = env_cfg.sim
    obs_dim = PursuitEvasion(env_cfg).obs_dim
    kernel0 = actor["MLP_0"]["Dense_0"]["kernel"]
    if kernel0.shape[0] != obs_dim:
        raise ExportError(
            f"the actor takes {kernel0.shape[0]}-dim observations, its env gives {obs_dim}"
        )
    g = _Graph()
    x = "obs"
    if ppo.normalize_observations:
        stats = params["obs_stats"]
        mean = np.asarray(stats.mean, np.float32)
        var = np.asarray(stats.var, np.float32)
        std = g.op("Sqrt", [g.op("Add", [g.const(var, "obs_var"), g.const(N.EPS, "eps")])])
        y = g.op("Div", [g.op("Sub", [x, g.const(mean, "obs_mean")]), std])
        lim = float(ppo.obs_clip)
        x = g.op("Clip", [y, g.const(-lim, "lo"), g.const(lim, "hi")], hint="obs_normalized")
    for k in range(len(net.actor_hidden)):
        x = _dense(g, x, actor["MLP_0"][f"Dense_{k}"], f"hidden{k}")
        if net.layer_norm:
            x = _layer_norm(g, x, actor["MLP_0"][f"LayerNorm_{k}"])
        x = _activation(g, x, net.activation)
    mean = _dense(g, x, actor["Dense_0"], "actor_mean")
    a = g.op("Add", [mean, g.const(np.asarray(hover_action(sim_cfg)), "hover")], hint="raw")
    finite = g.op("Where", [g.op("IsNaN", [a]), g.const(0.0, "zero"), a])
    g.nodes.append(
        helper.make_node("Clip", [finite, g.const(-1.0, "m1"), g.const(1.0, "p1")], ["action"])
    )
    a0 = g.op("Slice", ["action", *[g.const([v], "s", np.int64) for v in (0, 1, 1)]])
    rates_in = g.op("Slice", ["action", *[g.const([v], "s", np.int64) for v in (1, 4, 1)]])
    span = g.const(sim_cfg.thrust_max - sim_cfg.thrust_min, "span")
    half = g.op("Mul", [g.const(0.5, "half"), g.op("Add", [a0, g.const(1.0, "one")])])
    thrust = g.op("Add", [g.const(sim_cfg.thrust_min, "tmin"), g.op("Mul", [half, span])])
    rates = g.op("Mul", [rates_in, g.const(sim_cfg.rate_max, "rate_max")])
    g.nodes.append(helper.make_node("Concat", [thrust, rates], ["ctbr"], axis=-1))

    batch = "batch"
    graph = helper.make_graph(
        g.nodes,
        "agilepe_policy",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [batch, obs_dim])],
        [
            helper.make_tensor_value_info("action", TensorProto.FLOAT, [batch, 4]),
            helper.make_tensor_value_info("ctbr", TensorProto.FLOAT, [batch, 4]),
        ],
        g.inits,
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="agilepe",
        ir_version=IR_VERSION,
    )
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    return model


def policy_metadata(
    role: str, env_cfg: EnvConfig, source: str, cfg_hash: str, checkpoint: str = ""
) -> dict[str, str]:
    """The `agilepe.*` metadata of an exported policy (all values are strings, as ONNX wants)."""
    env = PursuitEvasion(env_cfg)
    s = env_cfg.sim
    return {
        "agilepe.format": FORMAT,
        "agilepe.role": role,
        "agilepe.agent_index": str(env.team(role).start),
        "agilepe.obs_dim": str(env.obs_dim),
        "agilepe.obs_layout": json.dumps(env.describe_observation()),
        "agilepe.control_dt": repr(s.control_dt),
        "agilepe.thrust_limits": json.dumps([s.thrust_min, s.thrust_max]),
        "agilepe.rate_max": json.dumps(list(s.rate_max)),
        "agilepe.gravity": repr(s.gravity),
        "agilepe.outputs": "action: clipped normalized action (N,4); ctbr: T m/s^2, rates rad/s FLU",
        "agilepe.env_config": json.dumps(to_dict(env_cfg), sort_keys=True),
        "agilepe.source_run": source,
        "agilepe.checkpoint": checkpoint,
        "agilepe.config_hash": cfg_hash,
    }


def export_policy(
    params: dict,
    net: NetworkConfig,
    ppo: PPOConfig,
    env_cfg: EnvConfig,
    role: str,
    source: str = "",
    cfg_hash: str = "",
    checkpoint: str = "",
) -> onnx.ModelProto:
    """The ONNX model of a deterministic learned policy with its metadata."""
    meta = policy_metadata(role, env_cfg, source, cfg_hash or config_hash(env_cfg), checkpoint)
    return build_graph(params, net, ppo, env_cfg, meta)


def export_run(run: str | Path, role: str, out: str | Path, force: bool = False) -> Path:
    """Export `role` of a learned policy to `out`: a run (its latest checkpoint), RUN@CHECKPOINT,
    a .ckpt file, a league (its newest member) or a league member L@ROLE:MEMBER."""
    from agilepe.config import ConfigError
    from agilepe.rl.run import load_spec

    out = Path(out)
    if out.exists() and not force:
        raise ExportError(f"{out} exists; pass --force to overwrite it")
    if not out.parent.is_dir():
        raise ExportError(f"{out.parent} is not a directory")
    spec = str(run)
    if spec.startswith("scripted:"):
        raise ExportError(f"{spec}: a scripted policy has no network to export; name a run")
    try:
        policy, params, cfg = load_spec(spec, role, deterministic=True, flag="RUN")
    except ConfigError as e:
        raise ExportError(str(e)) from None
    model = export_policy(
        params,
        cfg.net,
        cfg.ppo,
        cfg.env,
        role,
        source=spec,
        cfg_hash=config_hash(cfg),
        checkpoint=_checkpoint_name(spec, policy.label),
    )
    tmp = out.with_name(f".{out.name}.tmp")
    onnx.save(model, tmp)
    tmp.replace(out)
    return out


def _checkpoint_name(spec: str, label: str) -> str:
    """What the metadata calls the checkpoint: the file, the run's latest, or the member."""
    from agilepe.rl import checkpoint as C
    from agilepe.rl.run import split_spec

    path, selector = split_spec(spec)
    if path.is_file():
        return path.name
    if (path / "league.yaml").is_file():
        return label.rpartition("@")[2].partition(":")[2]
    if selector is not None:
        return f"{selector.removesuffix('.ckpt')}.ckpt"
    latest = C.latest(path)
    return latest.name if latest is not None else "latest"


def _numpy_tree(tree):
    if isinstance(tree, dict):
        return {k: _numpy_tree(v) for k, v in tree.items()}
    return np.asarray(tree, np.float32)


def max_abs(a: np.ndarray, b: np.ndarray) -> float:
    """Largest absolute difference of two arrays (inf where only one is non-finite)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    diff = np.where(same, 0.0, np.abs(a - b))
    return float(np.max(diff, initial=0.0)) if np.all(np.isfinite(diff)) else math.inf
