"""The `agilepe` command: help, flight measurements, clear errors."""

import json
import subprocess
import sys

import pytest

from agilepe.cli import main


def test_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "agilepe", "--help"], capture_output=True, text=True, check=True
    )
    assert "demo" in out.stdout and "config" in out.stdout


def test_fly_measures_configured_delays(capsys):
    assert main(["fly", "--json", "--duration", "3"]) == 0
    rows = {r["maneuver"]: r for r in json.loads(capsys.readouterr().out)["rows"]}
    assert rows["hover"]["max_displacement_m"] < 1e-4
    assert abs(rows["thrust step"]["measured_delay_s"] - 0.045) <= 0.0016
    assert abs(rows["roll flip"]["measured_delay_s"] - 0.030) <= 0.0016
    assert abs(rows["thrust step"]["measured_smoothing_s"] - 0.0064) <= 0.0016
    assert abs(rows["yaw spin"]["yaw_turned_deg"] - 360.0) < 0.5  # one full turn at ω_max
    assert rows["roll flip"]["final_tilt_deg"] < 0.5  # a full roll comes back level


def test_fly_table_output(capsys):
    assert main(["fly", "--duration", "1"]) == 0
    out = capsys.readouterr().out
    assert "hover drift" in out and "thrust step" in out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (
            ["fly", "--set", "train.env.sim.actuator.thrust_delay=2"],
            "train.env.sim.actuator.thrust_delay = 2.0 is out of range",
        ),
        (
            ["fly", "--set", "actuator.thrust_delay=2"],
            "give the field's full path, --set train.env.sim.actuator.thrust_delay=2",
        ),
        (["fly", "--set", "substeps"], "must look like field.path=value"),
        (["fly", "--duration", "-1"], "--duration = -1: must be in [0.1, 60] seconds"),
        (["config", "/nonexistent.yaml"], "config file not found"),
    ],
)
def test_bad_input_gets_clear_error(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_config_show_and_validate(tmp_path, capsys):
    assert main(["config"]) == 0
    assert "thrust_delay: 0.045" in capsys.readouterr().out
    f = tmp_path / "c.yaml"
    f.write_text("substeps: 5\n")
    assert main(["config", str(f)]) == 0
    assert "valid" in capsys.readouterr().out
