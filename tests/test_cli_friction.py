"""The command line's rough edges (issue 19): one config tree, `agilepe config` for every
section, what --frames means, the progress bar, the terminal table, help texts, start-up."""

from __future__ import annotations

import argparse
import io
import os
import subprocess
import sys
import time
from types import SimpleNamespace

import pytest
import yaml
from rich.console import Console

from agilepe.cli import build_parser, main
from agilepe.config import SECTIONS, ConfigError, dump_yaml, load_yaml, override, rebase
from agilepe.env import EnvConfig
from agilepe.league.commands import load_league_config
from agilepe.league.config import SelfPlayConfig
from agilepe.rl import commands as train_commands
from agilepe.rl.config_train import TrainConfig, load_config
from agilepe.sim.config import SimConfig


def run_main(argv, capsys) -> tuple[int, str, str]:
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, out, err


# ----- one config tree, one path per field ----------------------------------------------------

FULL = "train.env.sim.actuator.thrust_delay"


@pytest.mark.parametrize(
    "cls, section, paths",
    [
        (
            SimConfig,
            SECTIONS["sim"],
            [FULL, "env.sim.actuator.thrust_delay", "actuator.thrust_delay"],
        ),
        (
            EnvConfig,
            SECTIONS["env"],
            [FULL, "env.sim.actuator.thrust_delay", "sim.actuator.thrust_delay"],
        ),
        (TrainConfig, SECTIONS["train"], [FULL, "env.sim.actuator.thrust_delay"]),
        (SelfPlayConfig, SECTIONS["league"], [FULL]),
    ],
)
def test_the_full_path_works_for_every_section(cls, section, paths):
    for path in paths:
        cfg = override(cls(), [f"{path}=0.05"], section)
        node = cfg
        for part in rebase(FULL, section, cls).split("."):
            node = getattr(node, part)
        assert node == 0.05, path


@pytest.mark.parametrize(
    "argv, relative, full",
    [
        (["fly"], "actuator.thrust_delay", FULL),
        (["fly"], "sim.actuator.thrust_delay", FULL),
        (["eval", "--episodes", "1"], "sim.actuator.thrust_delay", FULL),
        (["replay", "--episodes", "1"], "env.sim.actuator.thrust_delay", FULL),
        (["train", "--out", "{tmp}/run"], "ppo.num_envs", "train.ppo.num_envs"),
        (["train", "--out", "{tmp}/run"], "env.sim.actuator.thrust_delay", FULL),
        (
            [
                "exploit",
                "scripted:flee",
                "--role",
                "pursuer",
                "--frames",
                "256",
                "--out",
                "{tmp}/x",
            ],
            "frames",
            "train.frames",
        ),  # fmt: skip
        (["config", "train"], "ppo.num_envs", "train.ppo.num_envs"),
        (["config", "env"], "history", "train.env.history"),
        (["config", "sim"], "substeps", "train.env.sim.substeps"),
    ],
)
def test_every_command_refuses_a_relative_path_and_names_the_full_one(
    tmp_path, capsys, argv, relative, full
):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, _, err = run_main([*argv, "--set", f"{relative}=3"], capsys)
    assert code == 2, err
    assert f"give the field's full path, --set {full}=3" in err, err
    assert not any(tmp_path.iterdir())  # refused before anything is written


def test_the_full_path_is_what_config_shows_and_takes(capsys):
    code, out, _ = run_main(["config", "sim", "--set", f"{FULL}=0.02"], capsys)
    assert code == 0 and f"{FULL}: 0.02" in out
    code, _, err = run_main(["config", "sim", "--set", "train.env.sim.nope=1"], capsys)
    assert code == 2 and "unknown field train.env.sim.nope" in err


def test_section_names_never_collide_with_field_names():
    # What makes the rebasing unambiguous: no config on the spine has a field called like a
    # section below the root.
    import dataclasses

    spine = {"train", "env", "sim"}
    for cls in (SimConfig, EnvConfig, TrainConfig):
        names = {f.name for f in dataclasses.fields(cls)}
        below = {"env": {"sim"}, "train": {"env"}}.get(
            {SimConfig: "sim", EnvConfig: "env", TrainConfig: "train"}[cls], set()
        )
        assert names & spine <= below, cls


def test_a_path_outside_the_commands_section_is_named(capsys):
    code, _, err = run_main(["fly", "--set", "train.frames=5"], capsys)
    assert code == 2 and "outside this command's config: it reads only train.env.sim.*" in err
    code, _, err = run_main(["eval", "--set", "train.env.sim.nope=1"], capsys)
    assert code == 2 and "unknown field train.env.sim.nope" in err


def test_every_command_reads_a_runs_config_file(tmp_path):
    cfg = load_config("quick", None, ["env.sim.actuator.thrust_delay=0.02", "env.history=7"])
    dump_yaml(cfg, tmp_path / "config.yaml")
    league = SelfPlayConfig(train=cfg)
    dump_yaml(league, tmp_path / "league.yaml")
    for name in ("config.yaml", "league.yaml"):
        f = tmp_path / name
        assert load_yaml(SimConfig, f, SECTIONS["sim"]).actuator.thrust_delay == 0.02
        assert load_yaml(EnvConfig, f, SECTIONS["env"]).history == 7
        assert load_config(None, str(f)).env.history == 7
    # A file of the command's own section is read as before.
    (tmp_path / "sim.yaml").write_text("substeps: 5\n")
    assert load_yaml(SimConfig, tmp_path / "sim.yaml", SECTIONS["sim"]).substeps == 5


def test_config_shows_every_section_with_its_set_paths(capsys):
    code, out, _ = run_main(["config"], capsys)
    assert code == 0
    for line in (
        "regime: ",
        "league.pool_capacity: ",
        "train.frames: ",
        "train.ppo.num_envs: ",
        f"{FULL}: 0.045",
    ):
        assert line in out, line
    code, out, _ = run_main(["config", "train", "--set", "train.ppo.num_envs=64"], capsys)
    assert code == 0 and "train.ppo.num_envs: 64" in out
    assert "train.frames: 8000000" in out  # the quick preset, what `agilepe train` starts from
    code, out, _ = run_main(["config", "sim"], capsys)
    assert code == 0 and "regime" not in out and f"{FULL}: 0.045" in out


def test_config_range_notation_is_the_error_messages(capsys):
    code, out, _ = run_main(["config", "train"], capsys)
    line = next(x for x in out.splitlines() if x.startswith("train.ppo.clip:"))
    assert line.endswith("(0, 1]")
    code, _, err = run_main(["config", "train", "--set", "train.ppo.clip=0"], capsys)
    assert code == 2 and "train.ppo.clip = 0.0 is out of range: must be in (0, 1]" in err


@pytest.mark.parametrize(
    "make, kind",
    [
        (lambda p: p.write_text("substeps: 5\n"), "sim"),
        (lambda p: p.write_text("num_obstacles: 2\nsim:\n  substeps: 4\n"), "env"),
        (lambda p: dump_yaml(load_config("quick"), p), "train"),
        (lambda p: p.write_text(open(_preset("quick.yaml")).read()), "train"),
        (lambda p: dump_yaml(load_league_config("quick"), p), "league"),
        (lambda p: p.write_text(open(_preset("league/quick.yaml")).read()), "league"),
    ],
)
def test_config_validates_a_file_of_any_section(tmp_path, capsys, make, kind):
    f = tmp_path / "c.yaml"
    make(f)
    code, out, _ = run_main(["config", str(f)], capsys)
    assert code == 0 and f"valid {kind} config" in out


def _preset(name: str) -> str:
    from agilepe.rl.config_train import PRESETS_DIR

    return str(PRESETS_DIR / name)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("substeps: 5\nrounds: 3\n", "unknown field substeps"),
        ("- 1\n- 2\n", "must hold a mapping"),
        ("a: [1, 2\n", "not valid YAML"),
        ("train:\n  ppo:\n    num_envs: 0\n", "train.ppo.num_envs = 0 is out of range"),
    ],
)
def test_config_rejects_bad_files_clearly(tmp_path, capsys, text, needle):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    code, _, err = run_main(["config", str(f)], capsys)
    assert code == 2 and needle in err


def test_unknown_fields_suggest_the_nearest(capsys):
    with pytest.raises(
        ConfigError, match=r"unknown field train.ppo.num_env \(did you mean train.ppo.num_envs"
    ):
        load_config("quick", None, ["ppo.num_env=3"])


def test_numbers_in_set_values():
    assert load_config("quick", None, ["frames=1e6"]).frames == 1_000_000
    with pytest.raises(ConfigError, match="frames must be an integer"):
        load_config("quick", None, ["frames=1.5"])
    with pytest.raises(ConfigError, match="is out of range"):
        load_config("quick", None, ["ppo.learning_rate=nan"])


# ----- what --frames means ------------------------------------------------------------------


def _args(**kw):
    base = dict(set=None, role=None, seed=None, frames=None, refine_frames=None, preset=None)
    base.update(config=None, opponent=None)
    return argparse.Namespace(**{**base, **kw})


def test_frames_is_stage_one_and_the_total_is_said():
    cfg = train_commands.build_config(_args(frames=200_000))
    text = train_commands.budget_text(cfg)
    assert "200,000 stage one (--frames) + 2,000,000 refinement (--refine-frames)" in text
    assert "= 2,200,000 frames" in text
    cfg = train_commands.build_config(_args(frames=200_000, refine_frames=0))
    assert not cfg.refine.enabled
    assert "= 200,000 frames" in train_commands.budget_text(cfg)
    cfg = train_commands.build_config(_args(refine_frames=1000))
    assert cfg.refine.enabled and cfg.refine.frames == 1000


# ----- progress bar and terminal output -----------------------------------------------------


class FakeRun:
    """What `run_with_progress` needs of a run: iterations that take `dt` seconds each."""

    def __init__(self, clock, compile_s: float, dt: float, n: int = 256) -> None:
        self.learners = [SimpleNamespace(role="pursuer")]
        self.clock, self.compile_s, self.dt, self.n = clock, compile_s, dt, n
        self.done = 0

    def total_frames(self):
        return 10_000_000

    def frames_done(self):
        return self.done

    def train(self, on_iteration, should_stop):
        for i in range(5):
            self.clock[0] += self.compile_s if i == 0 else self.dt
            self.done += self.n
            on_iteration({"pursuer/stage": 1, "pursuer/step_in_fov": 0.5})


def test_progress_bar_fits_80_columns_and_fps_excludes_compilation(monkeypatch):
    clock = [0.0]
    monkeypatch.setattr(train_commands.time, "perf_counter", lambda: clock[0])
    buf = io.StringIO()
    console = Console(file=buf, width=80, color_system=None, force_terminal=False)
    train_commands.run_with_progress(FakeRun(clock, compile_s=30.0, dt=0.1), console=console)
    last = [x for x in buf.getvalue().replace("\r", "\n").splitlines() if x.strip()][-1]
    assert "/10 M" in last and "ETA" in last  # the total is shown
    # 4 iterations of 256 frames in 0.4 s after the first (compiling) one: 2.56 k f/s.
    assert "2.56 k f/s" in last, last


def test_rate_waits_for_every_learner_to_compile():
    rate = train_commands.Rate(2)
    assert rate.update("pursuer", 256) is None
    assert rate.update("evader", 512) is None
    assert rate.update("pursuer", 768) is not None


def test_scripted_table_in_the_terminal_has_no_html(capsys):
    from agilepe.eval.commands import print_table
    from agilepe.eval.table import markdown

    rows = [
        {
            "pursuer": f"scripted:{p}",
            "evader": f"scripted:{e}",
            "in_fov_rate": 0.9,
            "in_fov_ci95": 0.02,
            "capture": 0.01,
            "out_of_bounds": 0.0,
        }
        for p in ("pn", "tracker")
        for e in ("flee", "hover")
    ]
    print_table(rows)
    out = capsys.readouterr().out
    assert "<br>" not in out and "0.900 ± 0.020" in out and "1 / 0" in out
    assert "<br>" in markdown(rows)  # what --markdown prints, for the README


# ----- help texts ---------------------------------------------------------------------------


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_every_option_of_every_command_has_help():
    missing = []
    for name, sub in _subparsers().items():
        for a in sub._actions:
            if a.help in (None, "") and not isinstance(a, argparse._HelpAction):
                missing.append(f"{name} {'/'.join(a.option_strings) or a.dest}")
    assert not missing, missing


def test_help_shows_defaults_where_there_are_defaults():
    for name, sub in _subparsers().items():
        for a in sub._actions:
            if a.default not in (None, False, argparse.SUPPRESS) and a.option_strings:
                assert "default" in (a.help or ""), f"{name} {a.option_strings}"
    eval_episodes = next(a for a in _subparsers()["eval"]._actions if a.dest == "episodes")
    assert "default 512" in eval_episodes.help
    replay = {a.dest: a for a in _subparsers()["replay"]._actions}
    assert "default 3" in replay["episodes"].help and "default replay.png" in replay["out"].help


# ----- start-up: the persistent compilation cache ------------------------------------------


def _timed_fly(cache: str) -> float:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "AGILEPE_COMPILE_CACHE": cache}
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "agilepe", "fly", "--duration", "0.5", "--json"],
        env=env,
        check=True,
        capture_output=True,
    )
    return time.perf_counter() - t0


def test_compilation_cache_is_written_and_can_be_turned_off(tmp_path):
    cache = tmp_path / "cache"
    _timed_fly(str(cache))
    assert any(cache.iterdir()), "the first start stored nothing"
    off = tmp_path / "off"
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "AGILEPE_COMPILE_CACHE": str(off)}
    subprocess.run(
        [sys.executable, "-m", "agilepe", "--no-compile-cache", "fly", "--duration", "0.5"],
        env=env,
        check=True,
        capture_output=True,
    )
    assert not off.exists()


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    from agilepe.cli_support import cache_dir

    monkeypatch.setenv("AGILEPE_COMPILE_CACHE", "off")
    assert cache_dir() is None
    monkeypatch.setenv("AGILEPE_COMPILE_CACHE", str(tmp_path / "c"))
    assert cache_dir() == tmp_path / "c"
    monkeypatch.delenv("AGILEPE_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "agilepe" / "jax"


def test_yaml_output_round_trips(capsys, tmp_path):
    code, out, _ = run_main(["config", "train", "--yaml"], capsys)
    assert code == 0
    f = tmp_path / "t.yaml"
    f.write_text(out)
    assert load_config(None, str(f)) == load_config("quick")
    assert yaml.safe_load(out)["frames"] == 8_000_000


def test_league_progress_bar_shows_its_total_in_80_columns():
    from agilepe.league import commands as league_commands

    cfg = load_league_config("quick")

    class FakeLeague:
        run_dir, round, sides, done = "runs/L", 0, {}, False

        def __init__(self):
            self.cfg = cfg

        def train(self, on_iteration, should_stop):
            on_iteration({"pursuer/frames": 1_000_000, "pursuer/step_in_fov": 0.5})

    buf = io.StringIO()
    console = Console(file=buf, width=80, color_system=None)
    league_commands.run_league(FakeLeague(), console=console)
    last = [x for x in buf.getvalue().splitlines() if x.strip()][-1]
    total = 2 * (cfg.train.frames + cfg.rounds * cfg.round_frames)
    total += 2 * cfg.train.refine.frames * cfg.train.refine.enabled  # the finals' refinement
    assert f"1 M/{train_commands.frames_text(total)} frames" in last, last
    assert "ETA" in last and len(last) <= 80


def test_a_train_field_given_to_the_league_without_its_prefix_is_pointed_at(capsys):
    code, _, err = run_main(["config", "league", "--set", "ppo.num_envs=64"], capsys)
    assert code == 2 and "--set train.ppo.num_envs=64" in err
    code, _, err = run_main(["config", "league", "--set", "nope=1"], capsys)
    assert code == 2 and "unknown field nope;" in err
