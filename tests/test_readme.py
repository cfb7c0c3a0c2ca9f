"""The README's worked examples run as written."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from swarmshape import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_python_example_runs(capsys):
    (code,) = _blocks("python")
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "summed potential radially unbounded: yes" in out


def test_toml_example_is_the_shipped_file_and_loads():
    (text,) = _blocks("toml")
    shipped = (ROOT / "examples" / "egg.toml").read_text(encoding="utf-8")
    assert tomllib.loads(text) == tomllib.loads(shipped)
    sc = parse_scenario(tomllib.loads(text), "egg.toml")
    assert sc.motion.rotates and len(sc.region) == 1
    assert load_scenario(str(ROOT / "examples" / "ball3d.toml")).dimension == 3


def test_readme_opens_with_two_commands():
    (first,) = _blocks("sh")[:1]
    commands = [line for line in first.splitlines() if line.strip()]
    assert len(commands) == 2
    assert "pytest" in commands[1]
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert commands[1] in ci


@pytest.mark.slow
def test_campaign_command_runs_as_written(tmp_path, monkeypatch):
    import shlex

    from swarmshape import campaign as cp
    from swarmshape.cli import main

    (command,) = [b.strip() for b in _blocks("sh") if "swarmshape campaign" in b]
    argv = shlex.split(command)
    assert argv[0] == ".venv/bin/swarmshape"
    monkeypatch.chdir(tmp_path)  # the default DIR is out/<name>-campaign under the working directory
    assert main(argv[1:]) == 0
    out = tmp_path / "out" / "paper-circle-campaign"
    rows = cp.read_journal(out)
    assert sorted(r["seed"] for r in rows) == list(range(8)) and all(r["status"] == "ok" for r in rows)
    for name in ("campaign.parquet", "summary.json", "summary.png"):
        assert (out / name).stat().st_size > 0
