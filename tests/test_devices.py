"""Data parallelism over devices and processes (`rl.devices`), on this CPU machine.

The multi-device runs happen in fresh processes (tests/devices_support.py): the device count
(`--xla_force_host_platform_device_count`) and the multi-process runtime must be set before JAX
is imported, and this process has one device. The 1- and 2-device runs (one process, about
50 s) are part of `make test`; the two-process run and the split match are marked slow.

Tolerance. Two devices compute the same update as one device with the same total arenas,
except for the association of float32 additions: each device sums its half of every batch
mean (PPO losses, hence gradients, and the running normalizer statistics) and an all-reduce
adds the halves. Measured after 3 iterations of the tiny run: parameters differ by at most
6e-8 in absolute value (float32 rounding of values of order 0.1), 2e-5 of how far training
moved them; the value normalizer's statistics (of order 10–40) by one ulp, so differences
are relative to the value where it exceeds 1. The tests allow 1e-6, and require the
difference to be below 1e-3 of the movement, so a wrong gradient average (a sum, or one
device's half) fails them. The rollouts themselves are the same bits on either count.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import agilepe
from agilepe.config import ConfigError
from agilepe.rl import devices as D
from agilepe.rl.config_train import load_config

SUPPORT = Path(__file__).with_name("devices_support.py")
ATOL = 1e-6
"""Allowed absolute difference between 1-device and 2-device parameters (see above)."""


def _env() -> dict:
    env = dict(os.environ)
    src = str(Path(agilepe.__file__).resolve().parents[1])
    env["PYTHONPATH"] = os.pathsep.join([src, env.get("PYTHONPATH", "")])
    # The support script adds its own device count; the suite's optimization level (conftest)
    # stays, since a level-3 compile of these programs took most of the run.
    level = [f for f in env.get("XLA_FLAGS", "").split() if "optimization_level" in f]
    env["XLA_FLAGS"] = " ".join(level)
    return env


def _load(out: Path, name: str) -> dict[str, np.ndarray]:
    with np.load(out / f"{name}.npz") as f:
        return dict(f)


def _max_diff(a: dict, b: dict) -> float:
    """Largest difference over every float leaf, relative where |b| > 1 (float32 rounding of
    the value normalizer's statistics, of order 10–40, is one ulp of them: 4e-6)."""
    assert a.keys() == b.keys()
    worst = 0.0
    for k in a:
        if a[k].dtype.kind == "f":
            scaled = np.abs(a[k] - b[k]) / np.maximum(np.abs(b[k]), 1.0)
            worst = max(worst, float(np.max(scaled, initial=0.0)))
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    return worst


def _params(tree: dict) -> dict:
    return {k: v for k, v in tree.items() if "_params" in k}


def _run(args: list[str]) -> None:
    """devices_support.py with `args`, in a fresh process; its stderr on failure."""
    proc = subprocess.run(
        [sys.executable, str(SUPPORT), *args],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> tuple[Path, dict]:
    """The 1- and 2-device runs and their cross-count resumes (one subprocess)."""
    out = tmp_path_factory.mktemp("devices")
    _run(["single", str(out)])
    return out, json.loads((out / "single.json").read_text())


def test_two_devices_equal_one_device_with_the_same_arenas(single):
    out, facts = single
    assert facts["devices"]["one"] == 1 and facts["devices"]["two"] == 2  # really split
    one, two, init = _load(out, "one"), _load(out, "two"), _load(out, "one_init")
    moved = _max_diff(_params(one), _params(init))
    assert moved > 1e-3  # training moved the parameters: the comparison is not vacuous
    diff = _max_diff(one, two)  # every leaf: parameters, Adam moments, statistics, step
    assert diff <= ATOL and diff <= 1e-3 * moved, (diff, moved)
    # Stepping and sampling do not depend on the split (partitionable threefry keys): after
    # the first rollout, which plays the same initial networks, every arena is the same up to
    # rounding. On a CPU without AVX-512 XLA vectorizes the halves differently (2.4e-7 seen);
    # a key or sampling that depended on the split would differ by O(1).
    assert _max_diff(_load(out, "one_rollout1"), _load(out, "two_rollout1")) <= 1e-6


def test_a_checkpoint_resumes_on_another_device_count(single):
    out, facts = single
    d = facts["devices"]
    assert (d["one_on2"], d["two_on1"], d["two_on2"]) == (2, 1, 2)
    assert facts["two_on1_config_devices"] == 1  # the new count is the run's config now
    # The file does not depend on where it is loaded: the 2-device checkpoint is the same
    # state on 1 and on 2 devices, bit for bit (train state and every arena).
    loaded1, loaded2 = _load(out, "two_on1_loaded"), _load(out, "two_on2_loaded")
    assert _max_diff(loaded1, loaded2) == 0.0
    # Resumed on the count it was saved on: bit-identical to the uninterrupted run.
    assert _max_diff(_load(out, "two_on2"), _load(out, "two")) == 0.0
    # Resumed on the other count: the uninterrupted run, within the reduction tolerance.
    assert _max_diff(_load(out, "two_on1"), _load(out, "two")) <= ATOL
    assert _max_diff(_load(out, "one_on2"), _load(out, "one")) <= ATOL


@pytest.mark.slow  # its own process and two more compiled matches: about 20 s
def test_a_match_split_over_devices_gives_the_same_episodes(tmp_path):
    _run(["play", str(tmp_path)])
    facts = json.loads((tmp_path / "play.json").read_text())
    one, two = np.asarray(facts["one"]), np.asarray(facts["two"])
    assert one.shape == (8,) and one.std() > 0  # episodes that differ, not one repeated
    np.testing.assert_allclose(two, one, rtol=0, atol=ATOL)


@pytest.mark.slow  # a warm-up, a round and evaluations, compiled for each count: minutes
def test_a_league_on_two_devices_equals_one_device(tmp_path):
    """FSP with a scripted share: the pools (every archived member) within the tolerance."""
    _run(["league", str(tmp_path)])
    facts = json.loads((tmp_path / "league.json").read_text())
    one, two = facts["one"], facts["two"]
    assert (one["draws_on"], two["draws_on"]) == (1, 2)
    assert one["members"] == two["members"] and one["iteration"] == two["iteration"]
    assert one["members"]["pursuer"] == ["iter0", "iter1"]
    pools_one, pools_two = _load(tmp_path, "league_one"), _load(tmp_path, "league_two")
    assert _max_diff(pools_one, pools_two) <= ATOL
    for a, b in zip(one["rounds"], two["rounds"], strict=True):  # the per-round evaluations
        for role in ("pursuer", "evader"):
            assert a[role]["in_fov_rate"] == pytest.approx(b[role]["in_fov_rate"], abs=1e-4)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow  # two more processes, each compiling the run: about 70 s on the busy 2 cores
def test_two_processes_equal_one_process_with_two_devices(single, tmp_path):
    """Two processes of one CPU device each, joined by jax.distributed on the loopback (gloo
    collectives), each stepping its own 4 arenas: the parameters of the 2-device run exactly.
    Exactly, because a 2-participant all-reduce adds two operands, and a + b == b + a."""
    out, _ = single
    port = str(_free_port())
    cmd = [sys.executable, str(SUPPORT), "multi", str(tmp_path), port]
    procs = [
        subprocess.Popen(
            [*cmd, str(i)], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for i in range(2)
    ]
    try:
        results = [p.communicate(timeout=600) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    for p, (_, err) in zip(procs, results, strict=True):
        assert p.returncode == 0, err[-3000:]
    facts = json.loads((tmp_path / "multi.json").read_text())
    assert facts == {"devices": 2, "processes": 2}
    assert _max_diff(_load(tmp_path, "multi"), _load(out, "two")) == 0.0
    # Each host wrote its own copy of the run (same gathered state), no shared disk needed.
    for i in range(2):
        assert (tmp_path / f"process{i}" / "checkpoints" / "iter_00000002.ckpt").is_file()


# ----- in this process (one device): validation and the runtime's environment variables -----


def test_arenas_must_split_over_the_devices():
    with pytest.raises(ConfigError, match=r"train\.ppo\.num_envs = 16 must be a multiple of"):
        load_config("quick", None, ["ppo.num_envs=16", "devices=3"])
    mesh = D.arena_mesh(1)
    D.check_arenas(7, mesh)  # one device takes any count
    with pytest.raises(ConfigError, match="JAX sees only 1"):
        D.arena_mesh(2)


def test_league_halves_must_split_over_the_devices():
    from agilepe.league.commands import load_league_config

    sets = ["train.ppo.num_envs=12", "train.ppo.minibatches=1", "train.devices=4"]
    with pytest.raises(ConfigError, match=r"each learner's half \(6 arenas\)"):
        load_league_config("quick", "fsp", sets)
    load_league_config("quick", "sp", sets)  # naive SP shares every arena: 12 splits over 4


def test_cli_devices_beyond_the_machine_is_a_clear_error(tmp_path, capsys):
    from agilepe.cli import main

    code = main(["train", "--out", str(tmp_path / "r"), "--devices", "2", "--quiet"])
    assert code == 2
    assert "train.devices = 2: JAX sees only 1" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()  # refused before anything was written


def test_initialize_from_env_reads_the_variables():
    assert D.initialize_from_env({}) is False  # nothing set: one process, untouched
    assert D.initialize_from_env({"SLURM_NTASKS": "1"}) is False  # a single-task job
    assert D.initialize_from_env({"SLURM_NTASKS": "4", "AGILEPE_DISTRIBUTED": "0"}) is False
    with pytest.raises(ConfigError, match="AGILEPE_NUM_PROCESSES, AGILEPE_PROCESS_ID is not"):
        D.initialize_from_env({"AGILEPE_COORDINATOR": "10.0.0.1:1234"})
    bad = {"AGILEPE_COORDINATOR": "h:1", "AGILEPE_NUM_PROCESSES": "2", "AGILEPE_PROCESS_ID": "2"}
    with pytest.raises(ConfigError, match=r"AGILEPE_PROCESS_ID = 2 must be in \[0"):
        D.initialize_from_env(bad)
    assert D.process_dir("runs/x") == "runs/x"  # process 0 keeps the run itself


def test_cli_records_the_device_count_in_the_run_config(tmp_path, monkeypatch):
    import yaml

    from agilepe.cli import main
    from agilepe.rl import commands
    from agilepe.rl.run import TrainRun

    # The command as it is, up to the run's directory: no trainers built, nothing trained.
    monkeypatch.setattr(TrainRun, "_learners", staticmethod(lambda cfg: []))
    monkeypatch.setattr(commands, "train_to_end", lambda *a: 0)
    sets = ["--set", "train.ppo.num_envs=8", "--set", "train.ppo.minibatches=1"]
    assert main(["train", "--quiet", *sets, "--out", str(tmp_path / "r")]) == 0
    stored = yaml.safe_load((tmp_path / "r" / "config.yaml").read_text())
    assert stored["devices"] == 1  # the default, every device JAX sees, as a number
