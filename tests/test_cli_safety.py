"""The command line as a careful user meets it (issue 19): nothing ignored or overwritten
silently, every failure a clear message with exit code 2, the user's files intact."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from agilepe.cli import main
from agilepe.config import ConfigError, dump_yaml, load_yaml, to_dict
from agilepe.league.config import SelfPlayConfig
from agilepe.rl import checkpoint as C
from agilepe.rl.config_train import TrainConfig, load_config
from agilepe.rl.run import TrainRun, load_spec
from agilepe.rl.runlog import read_metrics

TINY = [
    "train.ppo.num_envs=16",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.ppo.epochs=2",
    "train.net.actor_hidden=[32, 32]",
    "train.net.critic_hidden=[32, 32]",
    "train.frames=25600",  # 100 iterations of 256 frames: never finished by accident
    "train.refine.frames=512",  # 2 iterations
    "train.curriculum.anneal_frames=1024",
    "train.checkpoint_every=2",
    "train.tensorboard=false",
    "train.role=pursuer",
    "train.evader_opponent=scripted:hover",
]
SETS = [a for s in TINY for a in ("--set", s)]


def snapshot(root: Path) -> dict[str, str]:
    """Path → SHA-256 of every file under `root`."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def run_main(argv, capsys) -> tuple[int, str]:
    """(exit code, stderr) of `agilepe ARGV` in this process; argparse exits count too."""
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.fixture(scope="module")
def unfinished(tmp_path_factory) -> Path:
    """A tiny run stopped at iteration 3 (its latest checkpoint is iteration 2)."""
    d = tmp_path_factory.mktemp("runs") / "cut"
    TrainRun.create(load_config("quick", None, TINY), d).train(max_iterations=3)
    return d


@pytest.fixture(scope="module")
def finished(unfinished, tmp_path_factory) -> Path:
    """The unfinished run resumed with a smaller stage-one budget, trained to its end."""
    d = tmp_path_factory.mktemp("runs") / "done"
    shutil.copytree(unfinished, d)
    assert main(["train", "--quiet", "--resume", str(d), "--frames", "1024"]) == 0
    return d


# ----- resume: options are applied where safe, refused otherwise ----------------------------


@pytest.mark.parametrize(
    "extra",
    [
        ["--role", "evader"],
        ["--seed", "3"],
        ["--opponent", "scripted:flee"],
        ["--preset", "paper"],
        ["--set", "train.frames=100"],
        ["--out", "elsewhere"],
        ["--refine-frames", "0"],
    ],
)
def test_resume_refuses_options_it_cannot_apply(unfinished, extra, capsys):
    before = snapshot(unfinished)
    code, err = run_main(["train", "--resume", str(unfinished), *extra], capsys)
    assert code == 2
    assert extra[0] in err and "cannot change" in err
    assert snapshot(unfinished) == before


def test_resume_applies_a_new_stage_one_budget_and_says_so(finished, capsys):
    cfg = load_yaml(TrainConfig, finished / "config.yaml")
    _, meta = C.load(finished)
    assert cfg.frames == 1024 and meta["config"]["frames"] == 1024
    assert meta["learners"]["pursuer"]["stage"] == 3
    # 4 iterations of stage one (1024 frames), then the 2 of the refinement.
    assert meta["iteration"] == 6
    assert [r["step"] for r in read_metrics(finished)] == list(range(1, 7))


def test_resume_budget_below_what_was_trained_is_refused(unfinished, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(unfinished, d)
    before = snapshot(d)
    code, err = run_main(["train", "--resume", str(d), "--frames", "256"], capsys)
    assert code == 2 and "already trained 512 frames" in err
    assert snapshot(d) == before


def test_resume_budget_with_a_decaying_learning_rate_is_refused(unfinished, tmp_path, capsys):
    d = tmp_path / "run"
    shutil.copytree(unfinished, d)
    cfg = load_yaml(TrainConfig, d / "config.yaml")
    assert cfg.ppo.lr_schedule == "constant"
    run = TrainRun.resume(d)
    run.cfg = load_config("quick", None, [*TINY, "ppo.lr_schedule=linear"])
    with pytest.raises(ConfigError, match="lr_schedule = linear"):
        run.set_stage_one_frames(50000)


def test_resuming_a_finished_run_says_so(finished, capsys):
    before = snapshot(finished)
    code, err = run_main(["train", "--resume", str(finished)], capsys)
    assert code == 0 and "finished at iteration 6" in err
    code, err = run_main(["train", "--resume", str(finished), "--frames", "99999"], capsys)
    assert code == 2 and "finished at iteration 6" in err
    assert snapshot(finished) == before


def test_league_resume_refuses_options(tmp_path, capsys):
    d = tmp_path / "L"
    d.mkdir()
    dump_yaml(SelfPlayConfig(), d / "league.yaml")
    before = snapshot(d)
    for extra in (["--regime", "sp"], ["--set", "rounds=5"], ["--preset", "quick"]):
        code, err = run_main(["league", "--resume", str(d), *extra], capsys)
        assert code == 2 and extra[0] in err and "cannot change" in err
    assert snapshot(d) == before


# ----- SIGTERM is handled like Ctrl-C ---------------------------------------------------------


def _signal_after_new_iteration(run_dir: Path, after: int, signum: int) -> threading.Thread:
    def send():
        deadline = time.time() + 900  # compilation on a loaded machine can take minutes
        while time.time() < deadline:
            rows = read_metrics(run_dir)
            if rows and rows[-1]["step"] > after:
                os.kill(os.getpid(), signum)
                return
            time.sleep(0.02)

    t = threading.Thread(target=send, daemon=True)
    t.start()
    return t


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_stop_signal_checkpoints_then_exits_nonzero(unfinished, tmp_path, capsys, signum, code):
    d = tmp_path / "run"
    shutil.copytree(unfinished, d)
    _signal_after_new_iteration(d, 3, signum).join(0)
    got, err = run_main(["train", "--quiet", "--resume", str(d)], capsys)
    name = signal.Signals(signum).name
    assert got == code, err
    assert f"{name}: saved" in err and "--resume" in err
    _, meta = C.load(d)
    steps = [r["step"] for r in read_metrics(d)]
    assert meta["iteration"] == steps[-1] > 3  # nothing trained beyond the checkpoint
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    assert TrainRun.resume(d).iteration == meta["iteration"]


# ----- validate everything before writing anything --------------------------------------------


@pytest.mark.parametrize(
    "opponent, needle",
    [
        ("BAD", "--opponent BAD: no such directory"),
        ("scripted:nope", "unknown scripted policy"),
        ("scripted:pn", "is a pursuer"),
    ],
)
def test_a_failed_train_leaves_no_run_folder(tmp_path, capsys, opponent, needle):
    out = tmp_path / "X"
    argv = ["train", "--role", "pursuer", "--opponent", opponent, "--out", str(out)]
    code, err = run_main(argv, capsys)
    assert code == 2 and needle in err
    assert not out.exists()


def test_create_loads_opponents_before_writing_the_config(tmp_path):
    cfg = load_config("quick", None, [*TINY, f"evader_opponent={tmp_path / 'nothing'}"])
    with pytest.raises(ConfigError, match="no such directory"):
        TrainRun.create(cfg, tmp_path / "X")
    assert not (tmp_path / "X").exists()


@pytest.mark.parametrize("command", ["train", "league", "demo"])
def test_out_into_a_folder_of_other_files_is_refused(tmp_path, capsys, command):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    code, err = run_main([command, "--out", str(out)], capsys)
    assert code == 2 and "not empty and holds no run" in err
    assert snapshot(out) == {"notes.txt": hashlib.sha256(b"precious").hexdigest()}


@pytest.mark.parametrize("command", ["train", "league", "demo"])
def test_out_that_is_a_file_is_refused(tmp_path, capsys, command):
    f = tmp_path / "file"
    f.write_text("precious")
    code, err = run_main([command, "--out", str(f)], capsys)
    assert code == 2 and "is a file" in err
    assert f.read_text() == "precious"


def test_out_holding_another_kind_of_run_is_refused(unfinished, tmp_path, capsys):
    code, err = run_main(["league", "--out", str(unfinished)], capsys)
    assert code == 2 and "holds no league run (it is a train run)" in err
    code, err = run_main(["train", "--out", str(unfinished)], capsys)
    assert code == 2 and "--resume" in err


UNWRITABLE = Path("/sys/agilepe-test/out")


def _unwritable() -> bool:
    try:
        os.mkdir("/sys/agilepe-probe")
    except OSError:
        return True
    os.rmdir("/sys/agilepe-probe")
    return False


@pytest.mark.skipif(not _unwritable(), reason="needs a folder this user cannot write")
@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--out", str(UNWRITABLE)],
        ["league", "--out", str(UNWRITABLE)],
        ["demo", "--out", str(UNWRITABLE)],
        ["replay", "--out", str(UNWRITABLE / "r.png")],
    ],
)
def test_unwritable_output_is_refused_before_any_work(capsys, argv):
    t0 = time.perf_counter()
    code, err = run_main(argv, capsys)
    assert code == 2 and "cannot write in /sys" in err
    assert time.perf_counter() - t0 < 10  # refused before compiling anything


# ----- crosseval and replay never overwrite silently ------------------------------------------


def _fake_league(d: Path) -> Path:
    d.mkdir(parents=True)
    dump_yaml(SelfPlayConfig(), d / "league.yaml")
    return d


def test_crosseval_refuses_to_overwrite_payoff_files(tmp_path, capsys):
    d = _fake_league(tmp_path / "L")
    (d / "payoff.json").write_text('{"episodes": 32}')
    code, err = run_main(["crosseval", str(d), "--episodes", "8"], capsys)
    assert code == 2 and "would overwrite" in err and "--force" in err
    assert (d / "payoff.json").read_text() == '{"episodes": 32}'
    # --force passes the check (and then finds no checkpoint in this hand-made folder).
    code, err = run_main(["crosseval", str(d), "--episodes", "8", "--force"], capsys)
    assert code == 2 and "no checkpoint" in err


def test_crosseval_of_a_train_run_or_nothing_is_refused(unfinished, tmp_path, capsys):
    code, err = run_main(["crosseval", str(unfinished)], capsys)
    assert code == 2 and "not a league" in err
    code, err = run_main(["crosseval", str(tmp_path / "none")], capsys)
    assert code == 2 and "no such directory" in err


@pytest.mark.parametrize(
    "name, needle",
    [
        ("existing.txt", "must end in one of .png, .jpg, .jpeg, .svg, .pdf"),
        ("noext", "no suffix"),
        ("old.png", "the file exists; pass --force"),
    ],
)
def test_replay_refuses_bad_or_existing_out(tmp_path, capsys, name, needle):
    f = tmp_path / name
    f.write_text("precious")
    code, err = run_main(["replay", "--out", str(f)], capsys)
    assert code == 2 and needle in err
    assert f.read_text() == "precious"


def test_replay_writes_the_format_its_suffix_names(tmp_path, capsys):
    short = ["--episodes", "1", "--set", "train.env.episode_steps=20"]
    jpg = tmp_path / "r.jpg"
    assert main(["replay", *short, "--out", str(jpg)]) == 0
    assert jpg.read_bytes()[:2] == b"\xff\xd8"  # JPEG, not PNG bytes
    png = tmp_path / "r.png"
    png.write_text("old")
    assert main(["replay", *short, "--out", str(png), "--force"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ----- naming a policy: runs, checkpoints, league members ------------------------------------


def test_a_run_checkpoint_can_be_named(finished, capsys):
    _, p_stage1, _ = load_spec(f"{finished}@stage1", "pursuer")
    _, p_final, _ = load_spec(str(finished), "pursuer")
    _, p_file, _ = load_spec(str(finished / "checkpoints" / "stage1.ckpt"), "pursuer")
    a, b, c = (jax.tree.leaves(p) for p in (p_stage1, p_final, p_file))
    assert any(not np.array_equal(x, y) for x, y in zip(a, b))
    assert all(np.array_equal(x, y) for x, y in zip(a, c))
    with pytest.raises(ConfigError, match=r"no checkpoint 'nope' \(the run has: .*stage1"):
        load_spec(f"{finished}@nope", "pursuer")
    with pytest.raises(ConfigError, match="holds no evader"):
        load_spec(str(finished), "evader")


def test_a_checkpoint_of_another_observation_layout_is_refused_by_name(finished, tmp_path):
    # A policy trained under another observation layout (here 2 numbers shorter) must get an
    # error that says so, not a broadcasting failure inside JAX.
    tree, meta = C.load(finished)
    stats = tree["pursuer"]["train"]["obs_stats"]
    for k in ("mean", "var"):
        stats[k] = np.asarray(stats[k])[..., :-2]
    old = C.save(tmp_path / "old", "final", tree, meta)
    with pytest.raises(ConfigError, match=r"trained on observations of \d+ numbers; this version"):
        load_spec(str(old), "pursuer")


def _league_with_members(d: Path, members: int, exploiter: bool = False) -> list:
    """A league folder whose checkpoint holds `members` distinct pursuers and evaders, in the
    layout `agilepe.league.run.LeagueRun.save` writes."""
    from agilepe.env import PursuitEvasion
    from agilepe.policies.learned import policy_params
    from agilepe.rl import ppo

    cfg = SelfPlayConfig(train=load_config("quick", None, TINY))
    env = PursuitEvasion(cfg.train.env)
    pols = [
        policy_params(
            ppo.init_train_state(
                jax.random.PRNGKey(i),
                env.obs_dim,
                env.global_state_dim,
                4,
                cfg.train.net,
                cfg.train.ppo,
                1,
            )
        )
        for i in range(members)
    ]
    stacked = jax.tree.map(lambda *x: np.stack(x), *pols)
    names = [{"name": f"iter{i}"} for i in range(members)]
    if exploiter:  # the last slot is an exploiter's snapshot, which "the newest" skips
        names[-1] = {"name": "exploit1"}
    d.mkdir(parents=True)
    dump_yaml(cfg, d / "league.yaml")
    meta = {
        "format": 1,
        "kind": "league",
        "round": members - 1,
        "iteration": 9,
        "config": to_dict(cfg),
        "pools": {"pursuer": names, "evader": names},
    }
    C.save(d, "round_001", {"pools": {"pursuer": stacked, "evader": stacked}}, meta)
    return pols


def test_league_members_can_be_named(tmp_path, capsys):
    d = tmp_path / "L"
    pols = _league_with_members(d, 3)
    for spec, slot in ((f"{d}@pursuer:iter1", 1), (f"{d}@iter0", 0), (str(d), 2)):
        policy, params, _ = load_spec(spec, "pursuer")
        for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(pols[slot])):
            np.testing.assert_array_equal(x, y)
    x = tmp_path / "X"
    xpols = _league_with_members(x, 3, exploiter=True)
    for spec, slot in ((str(x), 1), (f"{x}@exploit1", 2)):
        _, params, _ = load_spec(spec, "pursuer")
        for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(xpols[slot])):
            np.testing.assert_array_equal(a, b)
    assert "iter1" in load_spec(f"{d}@pursuer:iter1", "pursuer")[0].label
    with pytest.raises(ConfigError, match=r"no pursuer member 'iter7'.*iter0, iter1, iter2"):
        load_spec(f"{d}@pursuer:iter7", "pursuer")
    with pytest.raises(ConfigError, match="names a evader, but --pursuer needs a pursuer"):
        load_spec(f"{d}@evader:iter1", "pursuer")
    argv = ["eval", "--pursuer", f"{d}@pursuer:iter1", "--episodes", "2", "--json"]
    assert main([*argv, "--set", "train.env.episode_steps=20"]) == 0
    assert '"pursuer": "' in capsys.readouterr().out


# ----- tracebacks become messages ------------------------------------------------------------


def _bad_files(tmp_path: Path) -> dict[str, Path]:
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(bytes(range(256)) * 4)
    folder = tmp_path / "folder.yaml"
    folder.mkdir()
    return {"binary": binary, "folder": folder}


@pytest.mark.parametrize("kind, needle", [("binary", "not a text file"), ("folder", "is a folder")])
@pytest.mark.parametrize(
    "argv",
    [
        ["fly", "--config"],
        ["eval", "--env-config"],
        ["replay", "--out", "{tmp}/r.png", "--env-config"],
        ["train", "--out", "{tmp}/o", "--config"],
        ["config"],
    ],
)
def test_a_binary_file_or_a_folder_as_yaml_is_a_message(tmp_path, capsys, argv, kind, needle):
    path = _bad_files(tmp_path)[kind]
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv] + [str(path)]
    code, err = run_main(argv, capsys)
    assert code == 2 and needle in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "-1", "0", "1e9"])
def test_fly_duration_outside_its_range_is_a_message(capsys, value):
    code, err = run_main(["fly", "--duration", value], capsys)
    assert code == 2 and "--duration" in err and "[0.1, 60]" in err


def test_unclear_messages_are_clear(unfinished, tmp_path, capsys):
    league = _fake_league(tmp_path / "L")
    code, err = run_main(["train", "--resume", str(league)], capsys)
    assert code == 2 and "this is a league run: continue it with `agilepe league --resume" in err
    code, err = run_main(["league", "--resume", str(unfinished)], capsys)
    assert code == 2 and "`agilepe train --resume" in err
    code, err = run_main(["eval", "--pursuer", str(tmp_path / "runs/missing")], capsys)
    assert code == 2 and "no such directory" in err
    code, err = run_main(["train", "--resume", str(tmp_path / "missing")], capsys)
    assert code == 2 and "--resume" in err and "no such directory" in err


def _cli(*argv: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "AGILEPE_COMPILE_CACHE": "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "agilepe", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        **kw,
    )


def test_output_into_a_closed_pipe_is_silent():
    # `agilepe config | head -1`: the reader goes away before the output is written.
    proc = _cli("config")
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipe" not in err, err


def test_ctrl_c_during_compilation_is_a_message(tmp_path):
    # The first seconds of `fly` are imports and XLA compilation.
    proc = _cli("fly", "--duration", "60")
    time.sleep(4)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    err = err.decode()
    assert proc.returncode == 130 and "interrupted" in err, (proc.returncode, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err


LEAGUE_TINY = [
    "train.ppo.num_envs=32",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.net.actor_hidden=[16]",
    "train.net.critic_hidden=[16]",
    "train.frames=2560",
    "train.curriculum.anneal_frames=256",
    "round_frames=2560",
    "rounds=2",
    "train.refine.frames=512",
    "eval_episodes=2",
    "checkpoint_every=50",
    "train.checkpoint_every=50",
    "train.tensorboard=false",
    "train.evader_opponent=scripted:flee",
    "train.pursuer_opponent=scripted:pn",
    "regime=fsp",
    "league.exploiter=none",  # a third trainer to compile; its resume is test_league_run's
]


@pytest.mark.slow
@pytest.mark.parametrize("where", ["warmup", "rounds"])
def test_sigterm_checkpoints_a_league_which_then_resumes(tmp_path, capsys, where):
    d = tmp_path / "L"
    watched = d / "warmup" if where == "warmup" else d
    _signal_after_new_iteration(watched, 1, signal.SIGTERM)
    argv = ["league", "--quiet", "--out", str(d), *[a for s in LEAGUE_TINY for a in ("--set", s)]]
    code, err = run_main(argv, capsys)
    assert code == 143 and "SIGTERM: saved" in err, err
    _, meta = C.load(watched)
    assert meta["iteration"] == read_metrics(watched)[-1]["step"]  # nothing lost
    code, err = run_main(["league", "--quiet", "--resume", str(d)], capsys)
    assert code == 0, err
    _, meta = C.load(d)
    assert meta["round"] == 3  # two rounds, then the refinement of the finals
    # Its members can be named; what they name is what the league itself loads.
    from agilepe.league.run import load_pools

    _, pools = load_pools(d)
    for role in ("pursuer", "evader"):
        _, params, _ = load_spec(f"{d}@{role}:iter1", role)
        slot = pools[role][1].index_of("iter1")
        want = pools[role][1].member_params(slot)
        for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(want)):
            np.testing.assert_array_equal(x, y)
