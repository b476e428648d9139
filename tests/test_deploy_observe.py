"""The runtime's observation builder reproduces the environment's observations bit for bit."""

import numpy as np
import pytest
from deploy_support import record_episode

from agilepe.deploy.observe import ObservationBuilder
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.sim.commands import clip_action

CONFIGS = {
    "1v1": EnvConfig(),
    "2v1-obstacles": EnvConfig(num_pursuers=2, num_evaders=1, num_obstacles=3, episode_steps=150),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_recorded_episode_bit_for_bit(name):
    env = PursuitEvasion(CONFIGS[name])
    rec, obstacles = record_episode(env, seed=0, steps=150, action_scale=0.4)
    assert len(rec["obs"]) > 50
    builder = ObservationBuilder(env.cfg, obstacles)
    got = []
    for t in range(len(rec["obs"])):
        got.append(builder.observe(rec["pos"][t], rec["quat"][t], rec["vel"][t]))
        builder.commanded(np.asarray(clip_action(rec["action"][t])))
    got = np.stack(got)
    assert got.dtype == np.float32
    # Bit for bit, except the opponent's body axes: a product of quaternion terms that XLA
    # contracts into fused multiply-adds differently in the env's step and in the builder's
    # own program (seen: 7e-9 apart in the 1v1 episode), so those agree to float32 rounding.
    att = np.zeros(env.obs_dim, bool)
    for key, sl in env.obs_layout.items():
        att[sl] = key.endswith("_attitude")
    exact = ~att
    assert np.array_equal(got[..., exact].view(np.uint32), rec["obs"][..., exact].view(np.uint32))
    np.testing.assert_allclose(got[..., att], rec["obs"][..., att], rtol=0, atol=1e-6)
    # The episode exercised the masking: opponents both seen and unseen.
    lay = env.obs_layout["opp0_history"]
    flags = rec["obs"][:, :, lay.start + 6]
    assert flags.min() == 0.0 and flags.max() == 1.0


def test_single_agent_commands_and_reset():
    env = PursuitEvasion(EnvConfig())
    b = ObservationBuilder(env.cfg)
    first = b.observe(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    b.commanded(np.array([0.5, 0.1, -0.2, 0.3]), agent=0)
    obs = b.observe(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    cmd = env.obs_layout["own_commands"]
    assert np.array_equal(obs[0, cmd][:4], np.float32([0.5, 0.1, -0.2, 0.3]))
    assert np.array_equal(obs[0, cmd][4:], first[0, cmd][:8])
    assert np.array_equal(obs[1, cmd], first[1, cmd])  # not commanded here: stays hover
    b.reset()
    again = b.observe(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    assert np.array_equal(again, first)
