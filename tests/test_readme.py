"""The worked examples of the README and of the documentation pages run as written."""

from __future__ import annotations

import re
import subprocess
import tomllib
from pathlib import Path

import pytest

from swarmshape import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TUTORIAL = ROOT / "docs" / "tutorial.md"
CAMPAIGNS = ROOT / "docs" / "guide" / "campaigns.md"


def _blocks(lang: str, page: Path = README) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)


@pytest.mark.parametrize("page", [README, TUTORIAL], ids=["readme", "tutorial"])
def test_python_example_runs(page, capsys, monkeypatch):
    code = _blocks("python", page)[0]
    monkeypatch.chdir(ROOT)  # the example names examples/egg.toml relative to the clone
    exec(compile(code, str(page.relative_to(ROOT)), "exec"), {})
    out = capsys.readouterr().out
    assert "summed potential radially unbounded: yes" in out
    assert "\nok " in out  # the 1 s run of 20 robots completed
    # With feedforward the rotating egg keeps (29): both identity checks pass (docs/theory.md §7).
    assert "| `vdot_identity` | passed |" in out and "| `moving_region_identity` | passed |" in out


@pytest.mark.parametrize("page", [README, TUTORIAL], ids=["readme", "tutorial"])
def test_toml_example_is_the_shipped_file_and_loads(page):
    (text,) = _blocks("toml", page)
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
    assert commands[1] in ci.splitlines()  # .ci/run's test line is the README's, whole


def test_readme_fits_two_screens_and_links_only_to_files_that_exist():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250
    targets = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    assert "docs/guide/scenario.md" in targets and "CONTRIBUTING.md" in targets
    assert [t for t in targets if not (ROOT / t).exists()] == []


@pytest.mark.slow
def test_campaign_command_runs_as_written(tmp_path, monkeypatch, capsys):
    import shlex

    from swarmshape import campaign as cp
    from swarmshape.cli import main

    (command,) = [b.strip() for b in _blocks("sh", CAMPAIGNS) if "swarmshape campaign" in b]
    argv = shlex.split(command)
    assert argv[0] == ".venv/bin/swarmshape"
    monkeypatch.chdir(tmp_path)  # the default DIR is out/<name>-campaign under the working directory
    assert main(argv[1:]) == 0
    out = tmp_path / "out" / "paper-circle-campaign"
    rows = cp.read_journal(out)
    assert sorted(r["seed"] for r in rows) == list(range(8)) and all(r["status"] == "ok" for r in rows)
    for name in ("campaign.parquet", "summary.json", "summary.png"):
        assert (out / name).stat().st_size > 0
    # the page's way to read campaign.parquet, with what the install brings
    (reader,) = [b for b in _blocks("python", CAMPAIGNS) if "campaign.parquet" in b]
    capsys.readouterr()  # the campaign's own lines
    exec(compile(reader, "docs/guide/campaigns.md", "exec"), {})
    printed = capsys.readouterr().out
    assert printed.startswith("8 ") and "max_velocity_error" not in printed.splitlines()[0]


# The theory behind the code lives in docs/theory.md; the planning notes it replaced are
# not in the repository, so nothing may cite them (the name is split so that this file
# does not cite them either).
THEORY = ROOT / "docs" / "theory.md"
PLANNING_NOTES = "SPEC" + ".md"
_IGNORED_DIRS = {".git", ".venv", "build", "dist", "out", "__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis"}


def _repository_files() -> list[Path]:
    """The files git tracks or would track (untracked but not ignored); a walk without git."""
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
            capture_output=True,
            check=True,
        ).stdout
        return [ROOT / name for name in out.decode("utf-8").split("\0") if name and (ROOT / name).is_file()]
    except (OSError, subprocess.CalledProcessError):
        return [
            p
            for p in ROOT.rglob("*")
            if p.is_file() and not any(part in _IGNORED_DIRS or part.endswith(".egg-info") for part in p.relative_to(ROOT).parts)
        ]


def _theory_sections() -> set[int]:
    return {int(m) for m in re.findall(r"^## (\d+)\. ", THEORY.read_text(encoding="utf-8"), flags=re.M)}


def _section_numbers(reference: str) -> list[int]:
    """'§9' -> [9]; '§2–§5' and '§§2–5' -> [2, 3, 4, 5]."""
    numbers = [int(n) for n in re.findall(r"\d+", reference)]
    return list(range(numbers[0], numbers[-1] + 1))


def test_nothing_cites_the_planning_notes():
    files = _repository_files()
    assert ROOT / "README.md" in files and THEORY in files
    citing = [str(p.relative_to(ROOT)) for p in files if PLANNING_NOTES.encode() in p.read_bytes()]
    assert citing == []


def test_theory_references_name_existing_sections():
    sections = _theory_sections()
    assert sections == set(range(1, 10))  # §1 robots ... §9 facts measured here
    cited: dict[str, list[int]] = {}
    for path in _repository_files():
        text = path.read_bytes().decode("utf-8", errors="replace")
        for ref in re.findall(r"docs/theory\.md (§§?\d+(?:\s*[–-]\s*§?\d+)?)", text):
            cited.setdefault(str(path.relative_to(ROOT)), []).extend(_section_numbers(ref))
    # The citations that replaced the planning notes' are there (README, code, tests;
    # not pinned to files, which other changes may split or rename).
    assert "README.md" in cited and len(cited) >= 4, sorted(cited)
    missing = {name: sorted(set(ns) - sections) for name, ns in cited.items() if set(ns) - sections}
    assert missing == {}
    # And the page's own cross-references (§7, §§2–5, ...) point inside it.
    internal = re.findall(r"§§?\d+(?:[–-]§?\d+)?", THEORY.read_text(encoding="utf-8"))
    assert internal and {n for ref in internal for n in _section_numbers(ref)} <= sections
