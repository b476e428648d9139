"""Run logger: JSON lines (flattened, converted, flushed), resume truncation, TensorBoard events."""

import json
import struct

import jax.numpy as jnp
import numpy as np
import pytest
from tensorboardX.proto import event_pb2

from agilepe.rl.runlog import RunLogger, flatten, read_metrics


def _strict_lines(run_dir):
    """metrics.jsonl parsed as strict JSON (NaN / Infinity literals rejected)."""

    def reject(token):
        raise AssertionError(f"non-standard JSON literal {token}")

    text = (run_dir / "metrics.jsonl").read_text()
    assert text.endswith("\n")
    return [json.loads(line, parse_constant=reject) for line in text.splitlines()]


def _events(run_dir):
    """Every Event of the TensorBoard files under run_dir/tb, parsed from the TFRecord framing."""
    events = []
    files = sorted((run_dir / "tb").glob("events.out.tfevents.*"))
    assert files, "no TensorBoard event file written"
    for path in files:
        data = path.read_bytes()
        offset = 0
        while offset < len(data):
            # uint64 length, uint32 length CRC, payload, uint32 payload CRC
            (length,) = struct.unpack_from("<Q", data, offset)
            start = offset + 12
            events.append(event_pb2.Event.FromString(data[start : start + length]))
            offset = start + length + 4
        assert offset == len(data)
    return events


def _scalars(run_dir):
    return [
        (v.tag, e.step, v.simple_value)
        for e in _events(run_dir)
        if e.HasField("summary")
        for v in e.summary.value
    ]


def test_lines_are_flattened_converted_and_flushed(tmp_path):
    log = RunLogger(tmp_path, tensorboard=False)
    row = log.log(
        np.int64(1),
        {
            "loss": jnp.float32(0.5),
            "ppo": {"kl": np.float64(0.01), "clip": {"frac": 0.25}},
            "count": np.int32(3),
            "flag": jnp.bool_(True),
            "nan": float("nan"),
            "inf": jnp.array([-jnp.inf]),
            "phase": "train",
        },
    )
    # Flushed before close: a crash right now would keep the line.
    (line,) = _strict_lines(tmp_path)
    log.close()
    assert line == row
    assert line["step"] == 1 and isinstance(line["time"], float) and line["time"] > 1.6e9
    expected = {"loss": 0.5, "ppo/kl": 0.01, "ppo/clip/frac": 0.25, "count": 3, "flag": 1}
    expected |= {"nan": None, "inf": None, "phase": "train"}
    assert {k: v for k, v in line.items() if k not in ("step", "time")} == expected
    assert type(line["count"]) is int and type(line["loss"]) is float
    assert read_metrics(tmp_path) == [line]


def test_each_call_is_one_line(tmp_path):
    with RunLogger(tmp_path, tensorboard=False) as log:
        for step in range(5):
            log.log(step * 10, {"x": step})
    rows = _strict_lines(tmp_path)
    assert [(r["step"], r["x"]) for r in rows] == [(0, 0), (10, 1), (20, 2), (30, 3), (40, 4)]
    with pytest.raises(RuntimeError, match="closed"):
        log.log(50, {"x": 5})


def test_bad_metrics_are_rejected(tmp_path):
    with RunLogger(tmp_path, tensorboard=False) as log:
        with pytest.raises(ValueError, match="'step' is reserved"):
            log.log(1, {"step": 3})
        with pytest.raises(ValueError, match=r"metric 'a/v' must be a scalar, got shape \(3,\)"):
            log.log(1, {"a": {"v": np.zeros(3)}})
    assert read_metrics(tmp_path) == []


def test_flatten_nested():
    assert flatten({"a": {"b": {"c": 1}, "d": 2}, "e": 3}) == {"a/b/c": 1, "a/d": 2, "e": 3}


def test_resume_drops_steps_after_the_checkpoint(tmp_path):
    with RunLogger(tmp_path, tensorboard=False) as log:
        for step in range(1, 11):
            log.log(step, {"x": step})
    with RunLogger(tmp_path, resume_from_step=6, tensorboard=False) as log:
        assert [r["step"] for r in read_metrics(tmp_path)] == [1, 2, 3, 4, 5, 6]
        for step in (7, 8):
            log.log(step, {"x": -step})
    rows = _strict_lines(tmp_path)
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6, 7, 8]
    assert [r["x"] for r in rows[-3:]] == [6, -7, -8]
    assert not list(tmp_path.glob(".*.tmp"))


@pytest.mark.parametrize("resume", [None, 2], ids=["append", "resume"])
def test_torn_last_line_from_a_crash_is_dropped(tmp_path, resume):
    with RunLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"x": 1})
        log.log(2, {"x": 2})
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 3, "x')
    assert [r["step"] for r in read_metrics(tmp_path)] == [1, 2]
    with RunLogger(tmp_path, resume_from_step=resume, tensorboard=False) as log:
        log.log(3, {"x": 3})
    assert [r["step"] for r in _strict_lines(tmp_path)] == [1, 2, 3]


def test_read_metrics_rejects_a_damaged_middle_line(tmp_path):
    (tmp_path / "metrics.jsonl").write_text('{"step": 1}\n{"step": \n{"step": 3}\n')
    with pytest.raises(ValueError, match="line 2 is not valid JSON"):
        read_metrics(tmp_path)
    assert read_metrics(tmp_path / "missing") == []


def test_tensorboard_events_hold_the_scalars(tmp_path):
    with RunLogger(tmp_path) as log:
        log.log(3, {"loss": 0.25, "a": {"b": np.int32(2)}, "phase": "eval"})
        log.log(4, {"loss": float("nan")})
    scalars = _scalars(tmp_path)
    assert ("loss", 3, 0.25) in scalars and ("a/b", 3, 2.0) in scalars
    assert not any(tag == "phase" for tag, _, _ in scalars)
    (nan_value,) = [v for tag, step, v in scalars if step == 4]
    assert np.isnan(nan_value)
    assert [r["step"] for r in read_metrics(tmp_path)] == [3, 4]


def test_resume_purges_later_tensorboard_steps(tmp_path):
    with RunLogger(tmp_path) as log:
        log.log(9, {"loss": 1.0})
    with RunLogger(tmp_path, resume_from_step=6) as log:
        log.log(7, {"loss": 0.5})
    # A SessionLog START at step 7 tells TensorBoard to discard the old run's steps ≥ 7.
    starts = [e.step for e in _events(tmp_path) if e.HasField("session_log")]
    assert starts == [7]
    # The old run's file is kept (TensorBoard hides its purged steps), not overwritten.
    assert len(list((tmp_path / "tb").glob("events.out.tfevents.*"))) == 2
    scalars = _scalars(tmp_path)
    assert ("loss", 9, 1.0) in scalars and ("loss", 7, 0.5) in scalars
