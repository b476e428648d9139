"""An exported policy at run time: onnxruntime session plus the metadata it was exported with."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from agilepe.config import ConfigError, from_dict
from agilepe.deploy.export import FORMAT
from agilepe.env import EnvConfig


@dataclass(frozen=True)
class PolicyInfo:
    """What the exported file says about itself."""

    role: str
    agent_index: int
    obs_dim: int
    control_dt: float
    thrust_limits: tuple[float, float]
    rate_max: tuple[float, float, float]
    gravity: float
    env_config: EnvConfig
    source_run: str
    checkpoint: str
    config_hash: str
    obs_layout: list[tuple[str, int, int]]


def read_info(model: onnx.ModelProto, where: str = "policy") -> PolicyInfo:
    """Parse and check the `agilepe.*` metadata of an exported model."""
    meta = {p.key: p.value for p in model.metadata_props}
    if meta.get("agilepe.format") != FORMAT:
        raise ConfigError(f"{where}: not an AgilePE policy export (format {FORMAT})")
    try:
        return PolicyInfo(
            role=meta["agilepe.role"],
            agent_index=int(meta["agilepe.agent_index"]),
            obs_dim=int(meta["agilepe.obs_dim"]),
            control_dt=float(meta["agilepe.control_dt"]),
            thrust_limits=tuple(json.loads(meta["agilepe.thrust_limits"])),
            rate_max=tuple(json.loads(meta["agilepe.rate_max"])),
            gravity=float(meta["agilepe.gravity"]),
            env_config=from_dict(EnvConfig, json.loads(meta["agilepe.env_config"])),
            source_run=meta.get("agilepe.source_run", ""),
            checkpoint=meta.get("agilepe.checkpoint", ""),
            config_hash=meta.get("agilepe.config_hash", ""),
            obs_layout=[tuple(x) for x in json.loads(meta["agilepe.obs_layout"])],
        )
    except KeyError as e:
        raise ConfigError(f"{where}: metadata lacks {e.args[0]}") from None


class OnnxPolicy:
    """Runs an exported policy on one observation at a time, on one CPU thread."""

    def __init__(self, path_or_model: str | Path | onnx.ModelProto, threads: int = 1):
        if isinstance(path_or_model, onnx.ModelProto):
            model, where = path_or_model, "policy"
        else:
            where = str(path_or_model)
            if not Path(path_or_model).is_file():
                raise ConfigError(f"{where}: no such policy file")
            try:
                model = onnx.load(str(path_or_model))
            except Exception as e:  # a truncated or foreign file
                raise ConfigError(f"{where}: not an ONNX model ({e})") from None
        self.info = read_info(model, where)
        opts = ort.SessionOptions()
        # One thread, no spinning: the control loop owns the core, and a thread pool's
        # wake-up costs more than a 100-kFLOP network.
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(
            model.SerializeToString(), opts, providers=["CPUExecutionProvider"]
        )

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(action (…, 4), ctbr (…, 4)) for observations (…, obs_dim)."""
        obs = np.asarray(obs, np.float32)
        flat = obs.reshape(-1, obs.shape[-1])
        action, ctbr = self.session.run(["action", "ctbr"], {"obs": flat})
        lead = obs.shape[:-1]
        return action.reshape(*lead, 4), ctbr.reshape(*lead, 4)
