"""Curriculum progress (schedule and gated), interpolated values, state round trip, Plateau."""

import json
import math

import pytest

from agilepe.config import ConfigError, field_docs, from_dict
from agilepe.rl.curriculum import VALUE_KEYS, Curriculum, CurriculumConfig, Plateau


def gated(**kw) -> CurriculumConfig:
    return CurriculumConfig(mode="gated", **kw)


def test_schedule_progress_zero_half_and_clamped():
    cur = Curriculum(CurriculumConfig(anneal_frames=1000), nominal_fov_deg=45.0)
    assert cur.progress == 0.0
    assert cur.update(0) == 0.0
    assert cur.update(500) == pytest.approx(0.5)
    assert cur.progress == pytest.approx(0.5)
    assert cur.update(1000) == 1.0
    assert cur.update(5000) == 1.0


def test_values_at_ends_and_midpoint():
    cfg = CurriculumConfig(anneal_frames=100, spawn_speed_end=2.0, pinned_share=0.2)
    cur = Curriculum(cfg, nominal_fov_deg=45.0)
    v = cur.values()
    assert tuple(v) == VALUE_KEYS
    assert v["spawn_speed"] == 0.0
    assert v["pinned_share"] == pytest.approx(0.2)  # the same at every progress
    assert v["obs_half_angle"] == pytest.approx(math.pi)
    assert v["randomization"] == pytest.approx(0.0)
    assert v["opponent_speed"] == pytest.approx(0.5)
    assert v["spawn_scale"] == pytest.approx(0.5)
    cur.update(50)
    v = cur.values()
    assert v["obs_half_angle"] == pytest.approx(math.radians(112.5))
    assert v["randomization"] == pytest.approx(0.5)
    assert v["opponent_speed"] == pytest.approx(0.75)
    assert v["spawn_scale"] == pytest.approx(0.75)
    assert v["spawn_speed"] == pytest.approx(1.0)
    cur.update(100)
    v = cur.values()
    assert v["obs_half_angle"] == pytest.approx(math.radians(45.0))
    assert v["randomization"] == pytest.approx(1.0)
    assert v["opponent_speed"] == pytest.approx(1.0)
    assert v["spawn_scale"] == pytest.approx(1.0)
    assert v["spawn_speed"] == pytest.approx(2.0)
    assert v["pinned_share"] == pytest.approx(0.2)


def test_disabled_gives_end_values():
    cfg = CurriculumConfig(enabled=False, randomization_end=0.8, opponent_speed_end=1.2)
    cur = Curriculum(cfg, nominal_fov_deg=60.0)
    assert cur.progress == 1.0
    cur.update(0, metric=0.0)
    v = cur.values()
    assert v["obs_half_angle"] == pytest.approx(math.radians(60.0))
    assert v["randomization"] == pytest.approx(0.8)
    assert v["opponent_speed"] == pytest.approx(1.2)
    assert v["spawn_scale"] == pytest.approx(1.0)


def test_gated_does_not_advance_below_threshold():
    cur = Curriculum(gated(gate_threshold=0.6, gate_window=5), nominal_fov_deg=45.0)
    for i in range(50):
        cur.update(i * 1000, metric=0.59)
    assert cur.progress == 0.0
    # Frames alone never move a gated curriculum.
    cur.update(10**12, metric=None)
    assert cur.progress == 0.0


def test_gated_advances_by_step_after_window_and_never_decreases():
    cur = Curriculum(gated(gate_threshold=0.6, gate_window=4, gate_step=0.25), 45.0)
    for _ in range(3):
        cur.update(0, metric=0.7)
    assert cur.progress == 0.0
    cur.update(0, metric=0.6)  # the threshold itself passes
    assert cur.progress == pytest.approx(0.25)
    assert cur.window == ()
    # A bad iteration clears the run: three good + one bad + three good does not pass.
    for m in (0.9, 0.9, 0.9, 0.1, 0.9, 0.9, 0.9):
        cur.update(0, metric=m)
        assert cur.progress == pytest.approx(0.25)
    cur.update(0, metric=0.9)
    assert cur.progress == pytest.approx(0.5)
    # Poor performance afterwards never takes progress back.
    for _ in range(20):
        cur.update(0, metric=0.0)
    assert cur.progress == pytest.approx(0.5)
    # None (no measurement) neither passes nor breaks the run; NaN breaks it.
    for m in (0.9, None, 0.9, float("nan"), 0.9, 0.9, None, 0.9):
        cur.update(0, metric=m)
    assert cur.progress == pytest.approx(0.5)
    cur.update(0, metric=0.9)
    assert cur.progress == pytest.approx(0.75)


def test_gated_clamps_at_one_exactly():
    cur = Curriculum(gated(gate_window=1, gate_step=0.1), nominal_fov_deg=30.0)
    for _ in range(25):
        cur.update(0, metric=1.0)
        assert 0.0 <= cur.progress <= 1.0
    assert cur.progress == 1.0
    assert cur.values()["obs_half_angle"] == pytest.approx(math.radians(30.0))
    cur = Curriculum(gated(gate_window=1, gate_step=0.1), nominal_fov_deg=30.0)
    for _ in range(10):
        cur.update(0, metric=1.0)
    assert cur.progress == 1.0  # ten steps of 0.1 reach 1 without round-off


@pytest.mark.parametrize("mode", ["schedule", "gated"])
def test_state_round_trip_continues_identically(mode):
    cfg = CurriculumConfig(mode=mode, anneal_frames=3000, gate_window=3, gate_step=0.15)
    metrics = [0.7, 0.8, 0.5, 0.9, 0.9, 0.95, 0.6, 0.61, 0.2, 0.9] * 3

    def step(cur, i):
        cur.update((i + 1) * 100, metrics[i])
        return cur.progress, cur.values()

    ref = Curriculum(cfg, 45.0)
    ref_trace = [step(ref, i) for i in range(30)]

    cur = Curriculum(cfg, 45.0)
    for i in range(15):
        step(cur, i)
    state = json.loads(json.dumps(cur.state_dict()))
    if mode == "gated":
        assert len(state["window"]) > 0  # the saved point sits mid-window
    resumed = Curriculum.from_state_dict(cfg, 45.0, state)
    assert resumed.progress == cur.progress
    assert resumed.values() == cur.values()
    trace = ref_trace[:15] + [step(resumed, i) for i in range(15, 30)]
    assert trace == ref_trace
    assert resumed.state_dict() == ref.state_dict()
    if mode == "gated":
        assert ref.progress > 0.0


def test_from_state_dict_rejects_incomplete_state():
    with pytest.raises(ValueError, match="window"):
        Curriculum.from_state_dict(CurriculumConfig(), 45.0, {"frames": 0, "gate_steps": 0})


@pytest.mark.parametrize(
    "data,needle",
    [
        ({"mode": "linear"}, "mode = 'linear' is not allowed"),
        ({"anneal_frames": 0}, "anneal_frames = 0 is out of range"),
        ({"gate_threshold": 1.5}, "gate_threshold = 1.5 is out of range"),
        ({"gate_window": 0}, "gate_window = 0 is out of range"),
        ({"gate_step": 0.0}, "gate_step = 0.0 is out of range"),
        ({"fov_start_deg": 200.0}, "fov_start_deg = 200.0 is out of range"),
        ({"randomization_end": -0.1}, "randomization_end = -0.1 is out of range"),
        ({"opponent_speed_start": -1.0}, "opponent_speed_start = -1.0 is out of range"),
        ({"spawn_separation_start": 0.0}, "spawn_separation_start = 0.0 is out of range"),
        ({"enabled": "yes"}, "enabled must be true or false"),
        ({"gate_windw": 3}, "unknown field gate_windw"),
    ],
)
def test_config_validation_names_field(data, needle):
    with pytest.raises(ConfigError) as e:
        from_dict(CurriculumConfig, data)
    assert needle in str(e.value)


def test_nominal_fov_validated_and_every_field_documented():
    with pytest.raises(ConfigError, match="nominal_fov_deg"):
        Curriculum(CurriculumConfig(), nominal_fov_deg=0.0)
    docs = field_docs(CurriculumConfig)
    names = set(CurriculumConfig.__dataclass_fields__)
    assert names == set(docs) and all(docs.values())


def test_plateau_rising_sequence_never_plateaus():
    p = Plateau(window=10, tolerance=0.01, min_iterations=20)
    assert not any(p.update(0.01 * i) for i in range(200))


def test_plateau_flat_sequence_after_min_iterations():
    p = Plateau(window=5, tolerance=0.01, min_iterations=30)
    flags = [p.update(1.0) for _ in range(40)]
    assert flags.index(True) == 29  # the 30th value
    assert all(flags[29:])
    # Fewer than 2·window values is never enough, whatever min_iterations says.
    p = Plateau(window=5, tolerance=0.01, min_iterations=0)
    flags = [p.update(1.0) for _ in range(12)]
    assert flags.index(True) == 9


def test_plateau_noisy_flat_with_tolerance_and_reset():
    # Alternating ±0.05 noise around a constant: 5-long window means are 0.49 or 0.51.
    seq = [0.5 + (0.05 if i % 2 else -0.05) for i in range(60)]
    tight = Plateau(window=5, tolerance=0.001, min_iterations=20)
    loose = Plateau(window=5, tolerance=0.05, min_iterations=20)
    tight_flags = [tight.update(v) for v in seq]
    loose_flags = [loose.update(v) for v in seq]
    # An odd window shifts the noise: every other comparison sees a rise of 0.02.
    assert not all(tight_flags[19:]) and any(tight_flags[19:])
    assert all(loose_flags[19:]) and not any(loose_flags[:19])
    loose.reset()
    assert loose.count == 0
    assert not any(loose.update(v) for v in seq[:19])


def test_plateau_drop_counts_and_nonfinite_ignored():
    p = Plateau(window=3, tolerance=0.01, min_iterations=6)
    for v in (1.0, 1.0, 1.0):
        assert not p.update(v)
    assert not p.update(float("nan"))
    assert p.count == 3
    for v in (0.5, 0.5):
        assert not p.update(v)
    assert p.update(0.5)  # a drop is not an improvement


def test_plateau_state_round_trip():
    seq = [min(1.0, 0.05 * i) for i in range(80)]
    ref = Plateau(window=8, tolerance=0.01, min_iterations=16)
    ref_flags = [ref.update(v) for v in seq]
    p = Plateau(window=8, tolerance=0.01, min_iterations=16)
    flags = [p.update(v) for v in seq[:30]]
    q = Plateau.from_state_dict(json.loads(json.dumps(p.state_dict())))
    flags += [q.update(v) for v in seq[30:]]
    assert flags == ref_flags
    assert any(ref_flags) and not all(ref_flags)


@pytest.mark.parametrize(
    "kw,needle",
    [
        ({"window": 0}, "window"),
        ({"tolerance": -1.0}, "tolerance"),
        ({"min_iterations": -1}, "min"),
    ],
)
def test_plateau_bad_arguments(kw, needle):
    with pytest.raises(ConfigError, match=needle):
        Plateau(**kw)


def test_the_pinned_share_reaches_every_arena():
    """A curriculum's `pinned_share` travels through the iteration values into each arena's
    runtime params, where new episodes read it (0 when the values leave it out)."""
    import jax
    import numpy as np

    from agilepe.env import EnvConfig, PursuitEvasion, batch_reset
    from agilepe.rl.learner import IterationValues, apply_values

    env = PursuitEvasion(EnvConfig())
    _, state = batch_reset(env, jax.random.PRNGKey(0), 4)
    cur = Curriculum(CurriculumConfig(pinned_share=0.25), nominal_fov_deg=45.0)
    state = apply_values(state, IterationValues.create(cur.values(), 0.05), 4)
    np.testing.assert_allclose(state.params.pinned_share, 0.25)
    older = {k: v for k, v in cur.values().items() if k != "pinned_share"}
    state = apply_values(state, IterationValues.create(older, 0.05), 4)
    np.testing.assert_allclose(state.params.pinned_share, 0.0)
