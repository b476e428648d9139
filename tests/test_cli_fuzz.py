"""Malformed input thrown at the `agilepe` command: paths, files, YAML, --set, numbers, and a
stop signal at a random moment of a short run (issue 19).

Every malformed case must exit non-zero with a message (never a traceback) and leave every
file of the workspace as it was; a run stopped at a random moment must resume to the same
parameters as an uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import typing
from pathlib import Path

import jax
import numpy as np
import pytest

from agilepe.cli import main
from agilepe.config import dump_yaml
from agilepe.league.config import SelfPlayConfig
from agilepe.rl import checkpoint as C
from agilepe.rl.config_train import TrainConfig, load_config
from agilepe.rl.run import TrainRun
from agilepe.rl.runlog import read_metrics

TINY = [
    "train.ppo.num_envs=16",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.ppo.epochs=1",
    "train.net.actor_hidden=[16]",
    "train.net.critic_hidden=[16]",
    "train.frames=10240",  # 40 iterations of 256 frames
    "train.refine.enabled=false",
    "train.curriculum.anneal_frames=1024",
    "train.checkpoint_every=3",
    "train.tensorboard=false",
    "train.role=pursuer",
    "train.evader_opponent=scripted:hover",
]
SEED = int(os.environ.get("AGILEPE_FUZZ_SEED", "19"))
"""Seed of the generated cases and of the signal's moment (set it to explore others)."""


def snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("ref") / "run"
    TrainRun.create(load_config("quick", None, TINY), d).train()
    return d


@pytest.fixture(scope="module")
def ws(tmp_path_factory, reference) -> dict[str, Path]:
    """A workspace of things a user may point the command at, by mistake or not."""
    root = tmp_path_factory.mktemp("ws")
    run = root / "run"
    shutil.copytree(reference, run)
    text = root / "notes.txt"
    text.write_text("precious notes\n")
    png = root / "old.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\nprecious")
    binary = root / "blob.yaml"
    binary.write_bytes(bytes(range(256)) * 8)
    folder = root / "folder.yaml"
    folder.mkdir()
    (root / "empty").mkdir()
    other = root / "other"
    other.mkdir()
    (other / "data.csv").write_text("a,b\n1,2\n")
    league = root / "league"
    league.mkdir()
    dump_yaml(SelfPlayConfig(), league / "league.yaml")
    (league / "payoff.json").write_text('{"episodes": 32}')
    bare_league = root / "bare_league"
    bare_league.mkdir()
    dump_yaml(SelfPlayConfig(), bare_league / "league.yaml")
    yamls = {
        "bad_yaml": "a: [1, 2\n",
        "list_yaml": "- 1\n- 2\n",
        "scalar_yaml": "42\n",
        "unknown_yaml": "gravty: 9.8\n",
        "tab_yaml": "a:\n\t- 1\n",
        "mixed_yaml": "substeps: 5\nrounds: 3\n",
        "wrongtype_yaml": "train: 5\n",
        "range_yaml": "actuator:\n  thrust_delay: 9\n",
    }
    paths = {}
    for name, content in yamls.items():
        paths[name] = root / f"{name}.yaml"
        paths[name].write_text(content)
    return {
        "root": root,
        "run": run,
        "text": text,
        "png": png,
        "binary": binary,
        "folder": folder,
        "empty": root / "empty",
        "other": other,
        "league": league,
        "bare_league": bare_league,
        "missing": root / "runs" / "missing",
        "new": root / "new",
        **paths,
    }


CASES = [
    # paths that are missing, of the wrong kind, or in the way
    "train --resume {missing}",
    "train --resume {text}",
    "train --resume {empty}",
    "train --resume {other}",
    "train --resume {league}",
    "train --out {text}",
    "train --out {other}",
    "train --out {run}",
    "train --out {league}",
    "train --role pursuer --opponent {missing} --out {new}",
    "train --role pursuer --opponent {text} --out {new}",
    "train --role pursuer --opponent {other} --out {new}",
    "train --role pursuer --opponent {run}@nope --out {new}",
    "train --role pursuer --opponent {run} --out {new}",
    "eval --pursuer {missing}",
    "eval --pursuer {text}",
    "eval --evader {run}@stage1",
    "eval --pursuer {bare_league}@pursuer:iter9",
    "eval --pursuer scripted:flee",
    "replay --out {png}",
    "replay --out {folder}",
    "replay --out {new}/x.gif",
    "replay --out {text}",
    "crosseval {missing}",
    "crosseval {run}",
    "crosseval {league}",
    "crosseval {bare_league} --episodes -1",
    "report {missing}",
    "report {run}",
    "report {bare_league} --out {text}",
    "league --resume {run}",
    "league --resume {missing}",
    "league --out {other}",
    "league --out {run}",
    "league --out {new} --set train.evader_opponent={run}",
    "demo --out {league} --set rounds=3",
    "demo --out {text}",
    "demo --out {run}",
    # files that are not YAML configs
    "fly --config {binary}",
    "fly --config {folder}",
    "fly --config {missing}",
    "fly --config {range_yaml}",
    "eval --env-config {bad_yaml}",
    "eval --env-config {unknown_yaml}",
    "train --config {list_yaml} --out {new}",
    "train --config {binary} --out {new}",
    "config {binary}",
    "config {folder}",
    "config {scalar_yaml}",
    "config {unknown_yaml}",
    "config {tab_yaml}",
    "config {mixed_yaml}",
    "config {wrongtype_yaml}",
    # --set
    "fly --set substeps",
    "fly --set =5",
    "fly --set a..b=1",
    "fly --set actuator=5",
    "fly --set substeps.x=1",
    "fly --set train.frames=5",
    "train --set train.ppo.num_envs=-1 --out {new}",
    "config train --set train.frames=1.5",
    "config train --set train.ppo.learning_rate=[1",
    "config league --set regime=xp",
    "config --set frames=3",
    "eval --set train.env.sim.rate_max=[1,2]",
    # numbers
    "fly --duration nan",
    "fly --duration inf",
    "fly --duration -0",
    "fly --duration abc",
    "eval --episodes 0",
    "eval --episodes 10000000",
    "eval --seed 99999999999999999999",
    "replay --episodes 17 --out {new}/r.png",
    "replay --seed -1 --out {new}/r.png",
    "train --frames 0 --out {new}",
    "train --seed -5 --out {new}",
    "train --resume {run} --frames -3",
    "train --refine-frames -1 --out {new}",
    "demo --episodes 0 --out {new}",
    # exploit, export, deploy, calibrate, behaviours, flight logs, the simulated vehicle
    "exploit {missing} --role pursuer --out {new}",
    "exploit {text} --role pursuer --out {new}",
    "exploit scripted:flee --role evader --out {new}",
    "exploit {run} --role pursuer --out {new}",
    "exploit {run} --role evader --out {text}",
    "exploit {run} --role evader --out {other}",
    "exploit {run} --role evader --set frames=5 --out {new}",
    "exploit {run} --role evader --episodes 0 --out {new}",
    "exploit {run} --role evader --frames -1 --out {new}",
    "export {missing} --out {new}/p.onnx",
    "export {text} --out {new}/p.onnx",
    "export {run} --out {text}",
    "export {run} --out {png}",
    "export scripted:flee --out {new}/p.onnx",
    "deploy --policy {missing}",
    "deploy --policy {text}",
    "deploy --policy {run} --config {binary}",
    "deploy --policy scripted:hover --set nope=1",
    "deploy --policy scripted:hover --max-seconds nan",
    "calibrate {missing} --out {new}/d.yaml",
    "calibrate {text} --out {new}/d.yaml",
    "calibrate {binary} --out {new}/d.yaml",
    "calibrate {png} --out {text}",
    "behaviours {missing}",
    "behaviours {text}",
    "behaviours {run} --episodes 0",
    "flightlog {missing}",
    "flightlog {text}",
    "flightlog {binary}",
    "vehicle --duration nan",
    "vehicle --udp nowhere",
    "vehicle --hover-thrust 2",
    "deploy-demo --duration nan --out {new}",
    "deploy-demo --seed -1 --out {new}",
    "deploy-demo --pursuer {missing} --out {new}",
]


def _argv(case: str, ws: dict[str, Path]) -> list[str]:
    return [part.format(**{k: str(v) for k, v in ws.items()}) for part in case.split()]


def _run(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's usage errors
        code = e.code
    return code, capsys.readouterr().err


def test_there_are_enough_cases():
    assert len(CASES) + len(GENERATED) >= 40


@pytest.mark.parametrize("case", CASES)
def test_malformed_input_is_a_message(ws, capsys, case):
    before = snapshot(ws["root"])
    code, err = _run(_argv(case, ws), capsys)
    assert code not in (0, None), f"{case} exited {code}"
    assert "Traceback" not in err, err
    assert "error:" in err, err  # ours ("error: …") or argparse's ("agilepe fly: error: …")
    assert snapshot(ws["root"]) == before, "a file of the workspace changed"
    assert not ws["new"].exists(), "a refused command left an output folder"


def _generated(seed: int, n: int) -> list[str]:
    """`config SECTION --set FIELD=VALUE` with values each field must refuse."""
    rng = random.Random(seed)
    fields = []

    def walk(cls, prefix):
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            tp = hints[f.name]
            if dataclasses.is_dataclass(tp):
                walk(tp, f"{prefix}{f.name}.")
            elif tp in (int, float, bool) or "range" in f.metadata or "choices" in f.metadata:
                fields.append((f"{prefix}{f.name}", tp, f.metadata))

    walk(TrainConfig, "train.")
    junk = ["'x'", "[1, 2, 3]", "{a: 1}", "null", "é☃", "''", "[", "1e999", "-1e999"]
    out = []
    for _ in range(n):
        path, tp, meta = rng.choice(fields)
        if tp is bool:
            value = rng.choice(["'yes'", "2", "null", "[true]"])
        elif "choices" in meta:
            value = rng.choice(["nope", "1", "[]", "PFSP"])
        elif "range" in meta and rng.random() < 0.6:
            lo, hi, lo_open, hi_open = meta["range"]
            below = lo - 1 - abs(lo) if lo is not None else None
            above = hi + 1 + abs(hi) if hi is not None else None
            value = repr(rng.choice([v for v in (below, above, float("nan")) if v is not None]))
        else:
            value = rng.choice(junk)
        out.append(f"config train --set {path}={value}")
    return out


GENERATED = _generated(SEED, 30)


@pytest.mark.parametrize("case", GENERATED)
def test_generated_bad_values_are_messages(ws, capsys, case):
    argv = case.split(" ", 3)
    code, err = _run([*argv[:3], argv[3]], capsys)
    assert code == 2, (case, err)
    assert "Traceback" not in err and err.startswith("error:"), err


# ----- a stop signal at a random moment of a short run ---------------------------------------


def _cmd(out: Path) -> list[str]:
    sets = [a for s in TINY for a in ("--set", s)]
    return [sys.executable, "-m", "agilepe", "train", "--quiet", *sets, "--out", str(out)]


@pytest.mark.parametrize(
    "signum, phase",
    [
        (signal.SIGTERM, "training"),
        (signal.SIGTERM, "loading"),
        (signal.SIGINT, "loading"),
        pytest.param(signal.SIGINT, "training", marks=pytest.mark.slow),
    ],
)
def test_a_run_stopped_at_a_random_moment_resumes_to_the_same_parameters(
    ws, reference, tmp_path, capsys, signum, phase
):
    rng = random.Random(SEED * 100 + signum + len(phase))
    out = tmp_path / "cut"
    before = snapshot(ws["root"])
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "AGILEPE_COMPILE_CACHE": "0"}
    proc = subprocess.Popen(_cmd(out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    if phase == "loading":  # a random moment of the imports and the first compilation
        time.sleep(rng.uniform(0.5, 4.0))
    else:  # a random moment of the 40 iterations (or just after the last)
        start = time.time()
        while time.time() - start < 300 and not (out / "metrics.jsonl").exists():
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 1.0))
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=300)
    err = err.decode()
    assert "Traceback" not in err, err
    name = signal.Signals(signum).name
    stopped = proc.returncode == 128 + signum
    assert stopped or proc.returncode == 0, (proc.returncode, err)
    if stopped:
        assert f"{name}: saved" in err or "interrupted" in err, err
    elif phase == "loading":
        pytest.fail("the run finished before the signal of the loading phase")
    assert snapshot(ws["root"]) == before
    # Resume (in this process: the reference compiled the same programs) to the end.
    if (out / "config.yaml").exists():
        assert main(["train", "--quiet", "--resume", str(out)]) == 0
    else:  # stopped before the run was created: it starts fresh
        argv = [a for a in _cmd(out)[3:]]
        assert main(argv) == 0
    capsys.readouterr()
    a, meta_a = C.load(reference)
    b, meta_b = C.load(out)
    assert meta_a["iteration"] == meta_b["iteration"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    steps = [r["step"] for r in read_metrics(out)]
    assert steps == list(range(1, meta_a["iteration"] + 1))
    shutil.rmtree(out)
