"""Checkpoints: bit-exact round trips, atomicity under crashes, corruption detection, retention."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from agilepe.rl import checkpoint as C
from agilepe.rl.checkpoint import CheckpointError


def _tree(seed: int = 0, width: int = 64):
    """A training-state-like pytree: flax-style params, an Adam state, a raw PRNG key."""
    rng = np.random.default_rng(seed)
    kernel = rng.standard_normal((width, 256)).astype(np.float32)
    # Values that a lossy round trip would alter: NaN with a payload, -0, inf, a denormal.
    kernel.view(np.uint32)[0, :4] = [0x7FC12345, 0x80000000, 0x7F800000, 0x00000001]
    params = {
        "actor": {"params": {"Dense_0": {"kernel": jnp.asarray(kernel), "bias": jnp.zeros(256)}}},
        "critic": {"params": {"Dense_0": {"kernel": jnp.asarray(kernel[:8, :8]) * 3.0}}},
    }
    opt = optax.adam(3e-4)
    opt_state = opt.init(params)
    grads = jax.tree.map(lambda x: jnp.ones_like(x) * 0.1, params)
    _, opt_state = opt.update(grads, opt_state, params)
    return {
        "params": params,
        "opt_state": opt_state,
        "key": jax.random.PRNGKey(seed + 7),
        "counts": jnp.arange(5, dtype=jnp.int32),
        "done": np.array([True, False, True]),
    }


def _assert_bit_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def test_round_trip_is_bit_exact(tmp_path):
    tree = _tree()
    meta = {"step": 123_456_789_012, "iteration": np.int64(40), "config": {"lr": 3e-4}}
    path = C.save(tmp_path, "iter_000040", tree, meta)
    assert path == tmp_path / "checkpoints" / "iter_000040.ckpt"

    restored, meta_back = C.load(path, like=tree)
    _assert_bit_equal(tree, restored)
    assert jax.tree.structure(restored) == jax.tree.structure(tree)
    assert type(restored["opt_state"]) is type(tree["opt_state"])
    assert isinstance(restored["params"]["actor"]["params"]["Dense_0"]["kernel"], jax.Array)
    assert meta_back == {"step": 123_456_789_012, "iteration": 40, "config": {"lr": 3e-4}}
    assert type(meta_back["step"]) is int

    raw, _ = C.load(path)
    assert isinstance(raw["key"], np.ndarray) and raw["key"].dtype == np.uint32
    np.testing.assert_array_equal(raw["key"], np.asarray(tree["key"]))


def test_typed_prng_keys_come_back_typed(tmp_path):
    tree = {"key": jax.random.key(3, impl="rbg"), "keys": jax.random.split(jax.random.key(1), 4)}
    C.save(tmp_path, "iter_1", tree, {})
    restored, _ = C.load(tmp_path, like=tree)
    for name in tree:
        assert restored[name].dtype == tree[name].dtype
        np.testing.assert_array_equal(
            jax.random.key_data(restored[name]), jax.random.key_data(tree[name])
        )
    raw, _ = C.load(tmp_path)
    assert raw["keys"].dtype == np.uint32 and raw["keys"].shape == (4, 2)


def test_load_from_run_dir_follows_latest(tmp_path):
    assert C.latest(tmp_path) is None and C.list_checkpoints(tmp_path) == []
    for step in (1, 2):
        C.save(tmp_path, f"iter_{step}", _tree(step), {"step": step})
    assert C.latest(tmp_path) == tmp_path / "checkpoints" / "iter_2.ckpt"
    assert (tmp_path / "checkpoints" / "latest").read_text() == "iter_2.ckpt\n"
    tree, meta = C.load(tmp_path, like=_tree())
    assert meta == {"step": 2}
    _assert_bit_equal(tree, _tree(2))
    assert [p.name for p in C.list_checkpoints(tmp_path)] == ["iter_1.ckpt", "iter_2.ckpt"]


def _no_temp_files(run_dir):
    return not list((run_dir / "checkpoints").glob("*.tmp"))


@pytest.mark.parametrize("failing_call", [0, 1], ids=["checkpoint-replace", "latest-replace"])
def test_crash_in_second_save_keeps_first(tmp_path, monkeypatch, failing_call):
    first = _tree(1)
    C.save(tmp_path, "iter_1", first, {"step": 1})
    real_replace, calls = os.replace, []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == failing_call + 1:
            raise OSError("simulated crash")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", flaky_replace)
    with pytest.raises(OSError, match="simulated crash"):
        C.save(tmp_path, "iter_2", _tree(2), {"step": 2})
    monkeypatch.undo()

    tree, meta = C.load(tmp_path, like=first)
    assert meta == {"step": 1}
    _assert_bit_equal(tree, first)
    assert _no_temp_files(tmp_path)
    # The checkpoint file itself went in before `latest` failed: complete, just not latest.
    names = [p.name for p in C.list_checkpoints(tmp_path)]
    assert names == (["iter_1.ckpt"] if failing_call == 0 else ["iter_1.ckpt", "iter_2.ckpt"])


def test_crash_while_writing_removes_temp(tmp_path, monkeypatch):
    C.save(tmp_path, "iter_1", _tree(1), {"step": 1})

    def failing_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", failing_fsync)
    with pytest.raises(OSError, match="disk full"):
        C.save(tmp_path, "iter_2", _tree(2), {"step": 2})
    monkeypatch.undo()
    assert _no_temp_files(tmp_path)
    assert C.load(tmp_path)[1] == {"step": 1}


def test_temp_files_are_never_checkpoints_and_dead_writers_are_cleaned(tmp_path):
    C.save(tmp_path, "iter_1", _tree(1), {"step": 1})
    directory = tmp_path / "checkpoints"
    dead = directory / f".iter_2.ckpt.{_dead_pid()}.ab_c1.tmp"
    alive = directory / f".iter_3.ckpt.{os.getpid()}.zz.tmp"
    for p in (dead, alive):
        p.write_bytes(b"AGPECKPT garbage of a writer that died mid-write")
    assert [p.name for p in C.list_checkpoints(tmp_path)] == ["iter_1.ckpt"]
    assert C.load(tmp_path)[1] == {"step": 1}

    C.save(tmp_path, "iter_4", _tree(4), {"step": 4})
    assert not dead.exists(), "a dead writer's temp file should be removed"
    assert alive.exists(), "a live writer's temp file must be left alone"


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


_SAVE_LOOP = textwrap.dedent(
    """
    import sys
    import numpy as np
    from agilepe.rl import checkpoint as C

    i = 0
    while True:
        i += 1
        x = np.full((512, 1024), i, np.float32)  # 2 MiB: a kill often lands mid-write
        C.save(sys.argv[1], f"iter_{i:06d}", {"x": x, "i": np.int32(i)}, {"step": i}, keep=3)
    """
)


def test_sigkill_during_saves_leaves_a_valid_latest(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _SAVE_LOOP, str(tmp_path)])
    try:
        deadline = time.monotonic() + 60.0
        while C.latest(tmp_path) is None:
            assert proc.poll() is None, "the saving subprocess died on its own"
            assert time.monotonic() < deadline, "the saving subprocess never saved"
            time.sleep(0.02)
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL

    state, meta = C.load(tmp_path)
    assert meta["step"] > 1, "the kill should come after several saves"
    assert int(state["i"]) == meta["step"]
    assert state["x"].shape == (512, 1024) and np.all(state["x"] == meta["step"])
    periodic = C.list_checkpoints(tmp_path)
    # keep=3, plus at most one more if the kill came between a save and its clean-up.
    assert 1 <= len(periodic) <= 4
    for p in periodic:
        s, m = C.load(p)
        assert int(s["i"]) == m["step"]


@pytest.fixture
def saved(tmp_path):
    return C.save(tmp_path, "iter_1", {"w": np.arange(1000, dtype=np.float32)}, {"step": 1})


def _flip(offset):
    """A corruption that flips one bit of the byte at `offset`."""

    def corrupt(data):
        b = bytearray(data)
        b[offset] ^= 0x01
        return bytes(b)

    return corrupt


@pytest.mark.parametrize(
    "corrupt, message",
    [
        (lambda data: data[:-10], "is truncated"),
        (lambda data: data[:20], "is truncated"),
        (lambda data: b"", "is truncated"),
        (_flip(-5), "checksum mismatch"),
        (_flip(C._HEADER.size + 2), "checksum mismatch"),  # inside the meta JSON
        (lambda data: b"PK\x03\x04" + data[4:], "not an AgilePE checkpoint (bad magic bytes)"),
        (lambda data: data[:8] + (99).to_bytes(4, "little") + data[12:], "format version 99"),
        (lambda data: data + b"\x00\x00", "2 bytes after its end"),
    ],
    ids=["truncated", "header", "empty", "payload-bit", "meta-bit", "magic", "version", "trailing"],
)
def test_damaged_file_raises_checkpoint_error(saved, corrupt, message):
    saved.write_bytes(corrupt(saved.read_bytes()))
    for source in (saved, saved.parent.parent):
        with pytest.raises(CheckpointError) as info:
            C.load(source)
        assert message in str(info.value)
        assert str(saved) in str(info.value)


def test_incompatible_template_names_the_leaf(tmp_path):
    C.save(tmp_path, "iter_1", _tree(width=64), {})
    expected = (
        "incompatible checkpoint: params/actor/params/Dense_0/kernel has shape (64, 256), "
        "expected (70, 256)"
    )
    with pytest.raises(CheckpointError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        C.load(tmp_path, like=_tree(width=70))

    like = _tree()
    like["counts"] = like["counts"].astype(jnp.float32)
    with pytest.raises(CheckpointError, match="counts has dtype int32, expected float32"):
        C.load(tmp_path, like=like)
    like = _tree()
    like["params"]["critic"]["params"]["Dense_1"] = {"kernel": jnp.zeros((2, 2))}
    with pytest.raises(CheckpointError, match="critic/params/Dense_1 is missing"):
        C.load(tmp_path, like=like)
    like = _tree()
    del like["done"]
    with pytest.raises(CheckpointError, match="done is not in the template"):
        C.load(tmp_path, like=like)


def test_a_field_added_later_keeps_the_templates_value(tmp_path):
    C.save(tmp_path, "iter_1", _tree(), {})  # written before the template grew "window"
    like = _tree()
    like["params"]["window"] = jnp.full((3, 2), 7.0)
    with pytest.raises(CheckpointError, match="params/window is missing"):
        C.load(tmp_path, like=like)
    tree, _ = C.load(tmp_path, like=like, added=("window",))
    np.testing.assert_array_equal(tree["params"]["window"], np.full((3, 2), 7.0))
    _assert_bit_equal(tree["params"]["actor"], _tree()["params"]["actor"])  # the rest loaded
    stored = _tree()
    stored["params"]["window"] = jnp.zeros((3, 2))
    C.save(tmp_path, "iter_2", stored, {})  # present in the file: the file's value wins
    tree, _ = C.load(tmp_path, like=like, added=("window",))
    np.testing.assert_array_equal(tree["params"]["window"], np.zeros((3, 2)))


def test_missing_checkpoints_are_reported(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        C.load(tmp_path)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        C.load(tmp_path / "nope.ckpt")
    path = C.save(tmp_path, "best", {"x": np.zeros(2)}, {})
    path.unlink()
    with pytest.raises(CheckpointError, match="names best.ckpt, which does not exist"):
        C.load(tmp_path)


def test_keep_retains_newest_periodic_and_all_protected(tmp_path):
    tree = {"x": np.zeros(3, np.float32)}
    for i in (1, 2, 9):
        C.save(tmp_path, f"iter_{i}", tree, {"step": i})
    C.save(tmp_path, "best", tree, {})
    C.save(tmp_path, "iter_10", tree, {"step": 10}, keep=2)
    names = [p.name for p in C.list_checkpoints(tmp_path)]
    # Numeric order (iter_10 after iter_9), protected names untouched.
    assert names == ["iter_9.ckpt", "iter_10.ckpt", "best.ckpt"]

    C.save(tmp_path, "final", tree, {}, keep=1)
    assert [p.name for p in C.list_checkpoints(tmp_path)] == [
        "iter_10.ckpt",
        "best.ckpt",
        "final.ckpt",
    ]
    # A checkpoint just saved is never removed, even with a lower number than the kept ones.
    C.save(tmp_path, "iter_3", tree, {"step": 3}, keep=1)
    assert C.latest(tmp_path).name == "iter_3.ckpt"
    assert {p.name for p in C.list_checkpoints(tmp_path)} >= {"iter_3.ckpt", "iter_10.ckpt"}


def test_bad_arguments_are_rejected(tmp_path):
    with pytest.raises(ValueError, match="keep = 0"):
        C.save(tmp_path, "iter_1", {}, {}, keep=0)
    for name in ("../evil", "latest", ".hidden", ""):
        with pytest.raises(ValueError, match="plain file name"):
            C.save(tmp_path, name, {}, {})
    with pytest.raises(TypeError, match="meta is not JSON-serializable"):
        C.save(tmp_path, "iter_1", {}, {"arr": np.zeros(3)})
    assert C.list_checkpoints(tmp_path) == []
