"""The swarmshape command: output, exit status, one-line errors without tracebacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarmshape.cli import main

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swarmshape", *args], capture_output=True, text=True, cwd=cwd, timeout=300, env={**os.environ}
    )


def test_shapes_lists_everything(capsys):
    assert main(["shapes"]) == 0
    out = capsys.readouterr().out
    for name in (
        "circle",
        "ring",
        "crescent",
        "polygon",
        "superellipse",
        "ellipsoid",
        "mass-damper",
        "added-mass",
        "paper-fine-ring",
    ):
        assert name in out


def test_show_prints_objectives_and_derived_terms(capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)  # unwrapped, as into a pipe (pytest-xdist's workers set COLUMNS)
    assert main(["show", "paper-ring"]) == 0
    out = capsys.readouterr().out
    for heading in (
        "f_1 [inner]",
        "Delta xi (7)",
        "xddot_r (15)",
        "Y (19)",
        "u (20)",
        "thetahat_dot (21)",
        "V_i (23)",
        "Vdot_i (29)",
    ):
        assert heading in out
    assert "Mdot - 2C skew-symmetric: proved" in out
    assert "summed potential radially unbounded: yes" in out


def test_show_latex(capsys):
    assert main(["show", "paper-circle", "--latex"]) == 0
    out = capsys.readouterr().out
    assert r"\max\left(0, f_{1}\right)" in out and r"\hat{M}" in out and r"\Delta x_{i1}" in out


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["show", "paper-circel"], "did you mean 'paper-circle'"),
        (
            ["show", "paper-circle", "--set", "controller.kp=-1"],
            "paper-circle: controller.kp: expected a number > 0, got -1 (set on the command line: controller.kp=-1)",
        ),
        (
            ["show", "paper-circle", "--set", "controller.rN=0.2"],
            "controller.rN: expected a number > controller.r",
        ),
        (["show", "nosuch.toml"], "cannot read 'nosuch.toml'"),
        (["bogus"], "invalid choice: 'bogus'"),
        (["show"], "the following arguments are required: scenario"),
        (["show", "paper-circle", "--set", "objective.2.k=0.5"], "expected an array of tables [[objective]]"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, fragment):
    proc = run(*args)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmshape: error: ")
    assert fragment in lines[0]
    assert "Traceback" not in proc.stderr


def test_injection_in_a_scenario_runs_nothing_and_writes_nothing(tmp_path):
    marker = tmp_path / "pwned"
    scenario = tmp_path / "evil.toml"
    scenario.write_text(
        f"""dimension = 2
[[objective]]
expr = "__import__('os').system('touch {marker}')"
"""
    )
    before = sorted(p.name for p in tmp_path.iterdir())
    proc = run("show", str(scenario), cwd=tmp_path)
    assert proc.returncode == 2 and "objective[1].expr" in proc.stderr and "Traceback" not in proc.stderr
    assert not marker.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_console_script_entry_point():
    # The installed console script is the same main().
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "swarmshape"]
    assert ep.value == "swarmshape.cli:main"


def test_progress_bar_shows_a_label(capsys):
    from swarmshape.cli import ProgressBar

    bar = ProgressBar(3, "verify demo", unit="checks")
    bar.update(1)
    bar.set_label("vdot_identity")
    bar.close()
    err = capsys.readouterr().err
    assert "verify demo" in err and "vdot_identity" in err and "1/3 checks" in err and " s [" not in err


def test_show_into_a_closed_pipe_ends_quietly():
    """`swarmshape show ... | head -1`: the reader leaves early; no traceback, exit 0."""
    # The rotating egg prints about 70 kB, more than a pipe holds: the writer meets the closed end.
    cmd = [sys.executable, "-m", "swarmshape", "show", str(ROOT / "examples" / "egg.toml")]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        first = proc.stdout.readline()
        proc.stdout.close()
        err = proc.stderr.read().decode()
        code = proc.wait(timeout=300)
    assert first.startswith(b"Scenario egg")
    assert code == 0 and "Traceback" not in err and "BrokenPipe" not in err, err


def test_the_summary_of_a_one_robot_run_says_robot(tmp_path, capsys):
    args = ["simulate", "paper-circle", "--robots", "1", "--duration", "0.2", "--out", str(tmp_path / "o")]
    assert main(args) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "; 1 robot, t = 0.2 s;" in line and "1 robots" not in line
    assert main([*args[:3], "2", *args[4:]]) == 0
    assert "; 2 robots, t = 0.2 s;" in capsys.readouterr().out


def test_version_and_the_top_level_error_name_the_program_once():
    from importlib import metadata

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"swarmshape {metadata.version('swarmshape')}"
    proc = run()
    assert proc.returncode == 2
    assert proc.stderr.strip() == "swarmshape: error: the following arguments are required: command"


def test_a_shorthand_and_a_set_of_the_same_key_must_agree(tmp_path, capsys):
    """``--robots 3 --set robots.count=0`` contradict each other: neither wins silently.  Two
    different values are refused; the same one twice is not."""
    out = tmp_path / "o"
    for given, said in (
        (
            ["--robots", "3", "--set", "robots.count=0"],
            "robots.count: expected one value, got --robots 3 and --set robots.count=0",
        ),
        (["--duration", "2", "--set", "simulation.duration = 1"], "got --duration 2 and --set simulation.duration = 1"),
        (["--seed", "4", "--set", "robots.seed=5"], "robots.seed: expected one value, got --seed 4 and --set robots.seed=5"),
        # two --set of one key (the last does not win silently)
        (
            ["--set", "robots.count=5", "--set", "robots.count=6"],
            "robots.count: expected one value, got --set robots.count=6 and --set robots.count=5",
        ),
    ):
        assert main(["simulate", "paper-circle", *given, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and said in err, err
    assert not out.exists()
    assert (
        main(["simulate", "paper-circle", "--robots", "2", "--set", "robots.count=2", "--duration", "0.02", "--out", str(out)])
        == 0
    )
    assert json.loads((out / "result.json").read_text())["robots"] == 2


def test_a_swarm_over_the_regions_capacity_is_said_before_the_run(tmp_path, capsys):
    # 3,000 robots in a region that holds about 53 run for minutes: the capacity warning comes
    # before the run, not only after it.  The paper's circle holds ~109 at
    # r = 0.3 m (sim.diagnose.region_capacity: pi 1.65^2 / (sqrt(3)/2 0.09) = 110 by hand).
    argv = ["simulate", "paper-circle", "--robots", "200", "--duration", "0.01", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    said = capsys.readouterr()
    first = said.err.splitlines()[0]
    assert first.startswith("swarmshape: warning: at t = 0, 200 robots in a region that holds about 1"), said.err
    assert "they cannot all keep r apart" in first
    assert main(["simulate", "paper-circle", "--robots", "50", "--duration", "0.01", "--out", str(tmp_path / "p")]) == 0
    assert "at t = 0" not in capsys.readouterr().err


def test_rosenbrock_from_an_outside_start_is_warned_about_before_the_run(tmp_path, capsys):
    # 25 robots outside, method rosenbrock: 170 s for 1.4e-4 s, so it is said, off a terminal too.
    # paper-circle-outside places every robot outside; 1e-5 s keeps the run itself short.
    argv = ["simulate", "paper-circle-outside", "--robots", "3", "--duration", "1e-5", "--out", str(tmp_path / "o")]
    assert main([*argv, "--set", 'simulation.method="rosenbrock"']) == 0
    assert 'warning: simulation.method = "rosenbrock" with 3 of 3 robots starting outside the region' in capsys.readouterr().err
    assert main([*argv, "--set", 'simulation.method="dopri5"']) == 0  # another method: nothing said
    assert "rosenbrock" not in capsys.readouterr().err
    inside = ["simulate", "paper-circle", "--robots", "3", "--duration", "0.01", "--out", str(tmp_path / "p")]
    assert main([*inside, "--set", 'simulation.method="rosenbrock"']) == 0  # inside: nothing said
    assert "rosenbrock" not in capsys.readouterr().err


def test_set_and_the_shorthands_are_validated_together(tmp_path):
    """``--set`` is validated with ``--robots`` and ``--duration`` applied, not against the
    scenario's own robot count and duration, which would refuse valid pairs."""
    out = tmp_path / "a"
    argv = ["simulate", "paper-circle", "--robots", "3", "--duration", "0.05", "--out", str(out)]
    assert main([*argv, "--set", "controller.alpha=[70, 70, 70]"]) == 0  # 3 gains for 3 robots, not 100
    # a floor of 30 s is below --duration 40 (not the scenario's 20 s): accepted, and every
    # attempt is below it, so the run stops after 100 of them
    argv = ["simulate", "paper-circle", "--robots", "3", "--duration", "40", "--out", str(tmp_path / "b")]
    assert main([*argv, "--set", "simulation.min_step=30"]) == 3
    assert "stayed below the floor 30 s for 100 attempts in a row" in (tmp_path / "b" / "result.json").read_text()
