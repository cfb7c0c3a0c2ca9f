"""Names are data: a scenario's name, labels and every free string reaching C, a path, LaTeX or Markdown.

A name is a short label (``symbolic.escape.LABEL_RULE``), refused in one line where it is
read; whatever still reaches an output goes through that output's escaper, tested here
directly (property tests) and through the outputs: an exported controller compiled with
``-Wall -Wextra -Werror`` and run by ``make``, a notebook's LaTeX, ``report.md``.
"""

from __future__ import annotations

import copy
import html
import re
import subprocess
from pathlib import Path

import pytest
import swarmshape.codegen as cg
import swarmshape.symbolic as S
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from swarmshape.codegen.export import export_sources
from swarmshape.symbolic.escape import as_label, c_comment, c_string, label_problem, latex_text, markdown_text
from swarmshape.symbolic.latex import controller_latex, objective_latex
from swarmshape.verify.checks import Check
from swarmshape.verify.report import markdown_table
from test_hardening import BASE, CUSTOM, toml_text

from swarmshape import Scenario, ScenarioError, load_scenario
from swarmshape.cli import main
from swarmshape.scenario import scenario_latex

MARK = "NAME_PWNED"
#: Closes the comment it is written into, defines a constructor that runs a command, reopens one.
C_INJECTION = f'*/ int system(const char *); __attribute__((constructor)) static void pwn(void) {{ if (system("touch {MARK}")) return; }} /*'
#: The same on lines of its own, once per translation unit (the name is in the .c and in the .h it includes).
C_INJECTION_LINES = (
    "*/\n#ifndef PWN\n#define PWN\nint system(const char *);\n"
    f'__attribute__((constructor)) static void pwn(void) {{ if (system("touch {MARK}")) return; }}\n#endif\n/*'
)
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]

REFUSED_NAMES = [
    C_INJECTION,
    "/tmp/x",
    "../../x",
    "a/b",
    "a\nb",
    "a\rb",
    "cost $5",
    "a\\b",
    "a}b",
    "a{b",
    ".",
    "..",
    ".hidden",
    "-v",
    " padded",
    "padded ",
    "",
    "x" * 65,
    "caf\u00e9",
    "a\u202eb",
]


def _one_line_refusal(capsys, fragment: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("swarmshape: error: ") and fragment in lines[0], err
    assert "Traceback" not in err
    return lines[0]


# ---- the label rule, where a name is read ----


def with_key(data: dict, path: str, value: object) -> dict:
    """A copy of ``data`` with the dotted ``path`` (list entries 0-based) set to ``value``."""
    data = copy.deepcopy(data)
    *parents, last = path.split(".")
    node = data
    for p in parents:
        node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
    node[last] = value
    return data


@pytest.mark.parametrize("name", REFUSED_NAMES)
def test_a_scenario_name_that_is_not_a_label_is_refused_in_one_line_and_nothing_is_written(tmp_path, monkeypatch, capsys, name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text({"name": name, **BASE}), encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"^s\.toml: name: expected a short label \(1 to 64 ASCII letters") as info:
        load_scenario("s.toml")
    assert "\n" not in str(info.value)
    assert str(info.value).endswith(f"got {name[:40]!r}" + (f"... ({len(name)} characters)" if len(name) > 40 else ""))
    for command in (["simulate"], ["verify"], ["codegen", "--out", "c"], ["campaign", "--runs", "2", "--vary", "seed"]):
        assert main([command[0], "s.toml", *command[1:]]) == 2
        _one_line_refusal(capsys, "name: expected a short label")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"], "nothing written"
    assert not Path(MARK).exists()


@pytest.mark.parametrize("name", ["../../x", "a/b", "a\nb", "cost $5", "a}b", "a\\b"])
def test_a_name_set_on_the_command_line_is_refused_in_one_line(tmp_path, monkeypatch, capsys, name):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "paper-circle", "--robots", "3", "--duration", "0.05", "--set", f"name={name}"]) == 2
    line = _one_line_refusal(capsys, "paper-circle: name: expected a short label")
    assert "(set on the command line: " in line
    assert list(tmp_path.iterdir()) == []


def test_an_absolute_name_writes_nothing_outside_out(tmp_path, monkeypatch, capsys):
    """``out / "/abs"`` is ``/abs``: the name ``<tmp>/elsewhere`` would have been the output folder."""
    monkeypatch.chdir(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    (tmp_path / "s.toml").write_text(toml_text({"name": str(elsewhere), **BASE}), encoding="utf-8")
    assert main(["simulate", "s.toml", "--robots", "3", "--duration", "0.05"]) == 2
    _one_line_refusal(capsys, "name: expected a short label")
    assert not elsewhere.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


@pytest.mark.parametrize(("key", "field"), [("objective.0.label", "objective[1].label"), ("model.name", "model.name")])
@pytest.mark.parametrize("value", ["a|b", "x}\\y", "*/ /*", "a\nb"])
def test_labels_and_model_names_follow_the_rule(tmp_path, monkeypatch, capsys, key, field, value):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text(with_key(CUSTOM, key, value)), encoding="utf-8")
    with pytest.raises(
        ScenarioError, match=rf"^s\.toml: {re.escape(field)}: expected a short label .*, got {re.escape(repr(value))}$"
    ):
        load_scenario("s.toml")
    assert main(["show", "s.toml"]) == 2
    _one_line_refusal(capsys, f"{field}: expected a short label")


@pytest.mark.parametrize("name", ["../x", "a\nb", "/tmp/x", "a}b"])
def test_python_names_are_refused_where_they_become_the_scenarios(name):
    with pytest.raises(ScenarioError, match=r"^Scenario\.from_region: name: expected a short label"):
        Scenario.from_region(S.circle(), count=4, name=name)
    built = Scenario.from_region(S.circle(), count=4, name="ok")
    with pytest.raises(ScenarioError, match=r"^Scenario\.from_region: name: expected a short label .*\(set in Python: name="):
        built.with_overrides(set={"name": name})
    with pytest.raises(ScenarioError, match=r"^paper-circle: name: expected a short label .*\(set in Python: name="):
        load_scenario("paper-circle").with_overrides(set={"name": name})


def test_a_name_derived_from_a_region_or_a_file_is_made_a_label(tmp_path):
    """No ``name`` given: the region's name (``circle & cut`` from ``&``) or the file's stem, each
    character the rule does not allow written ``_``; a label keeps its own."""
    x1, x2 = sp.symbols("x1 x2", real=True)
    cut = S.Region((S.Objective(x1 + x2 - 5, 2),), "../../cut")
    assert Scenario.from_region(S.circle() & cut, count=4).name == "circle _ .._.._cut"
    assert Scenario.from_region(S.Region(S.circle().objectives, "../../x"), count=4).name == "_.._x"
    assert Scenario.from_region(S.circle(), count=4).name == S.circle().name
    odd = tmp_path / "run (v2) $x.toml"
    odd.write_text(toml_text(BASE), encoding="utf-8")
    assert load_scenario(str(odd)).name == "run _v2_ _x"
    assert as_label("...") == "scenario" and as_label("-.x") == "x"


def test_the_default_folder_is_refused_when_it_resolves_outside_out(tmp_path, monkeypatch, capsys):
    """A symbolic link planted at out/<name> does not lead the run's files elsewhere."""
    monkeypatch.chdir(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "paper-circle").symlink_to(elsewhere)
    assert main(["simulate", "paper-circle", "--robots", "3", "--duration", "0.05"]) == 2
    line = _one_line_refusal(capsys, "--out: expected the default folder 'out/paper-circle' inside out/")
    assert str(elsewhere) in line and list(elsewhere.iterdir()) == []


def test_a_valid_name_with_spaces_dots_and_dashes_round_trips(tmp_path, monkeypatch):
    """``_draft run-2.0 b_c`` is a label: its folder is out/<name>, its LaTeX and Markdown are
    escaped (a word-initial ``_`` opens emphasis in Markdown, every ``_`` is a subscript in LaTeX)."""
    name = "_draft run-2.0 b_c"
    assert label_problem(name) is None
    sc = load_scenario("paper-circle").with_overrides(set={"name": name}, robots=3, duration=0.05)
    assert sc.name == name
    tex = scenario_latex(sc)
    assert tex.startswith(r"$$\_\text{draft run-2.0 b}\_\text{c}\quad ")
    assert _unlatex(tex[2 : tex.index(r"\quad")]) == name
    report = sc.verify(only=["model_structure"], budget=None)
    files = report.save(tmp_path / "rep")
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.startswith(r"# Verification of \_draft run-2.0 b_c: ")
    page = (tmp_path / "rep" / "report.html").read_text()
    assert f"<h1>Verification of {html.escape(name)}: " in page and {p.name for p in files} >= {"report.md"}
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "paper-circle", "--robots", "3", "--duration", "0.05", "--set", f"name={name}"]) == 0
    assert (tmp_path / "out" / name / "result.json").exists()


# ---- the escapers ----


def _closes_c_comment(text: str) -> bool:
    return "*/" in text or "/*" in text or "??" in text or "\\" in text or any(not " " <= ch <= "~" for ch in text)


@settings(max_examples=400, deadline=None)
@given(st.text())
def test_c_comment_text_never_closes_a_comment_nor_leaves_its_line(text):
    out = c_comment(text)
    assert not _closes_c_comment(out)
    assert not _closes_c_comment(f"/* {out} */"[2:-2])  # nor with the template's spaces around it
    assert c_comment(out) == out  # safe text is kept as it is


@settings(max_examples=300, deadline=None)
@given(st.text())
def test_c_string_is_one_literal_of_printable_ascii(text):
    out = c_string(text)
    assert out[0] == out[-1] == '"' and all(" " <= ch <= "~" for ch in out)
    body = out[1:-1]
    assert "??" not in body
    unescaped_quote = re.search(r'(?<!\\)(\\\\)*"', body)
    assert unescaped_quote is None, out


HOSTILE_C = [C_INJECTION, C_INJECTION_LINES, 'a"b\\c\n??/d\x00e', "\u202e*/ caf\u00e9 \U0001f600 \\\n", "??=??(??<", "x\\"]


def test_c_escapes_compile_and_a_literal_prints_its_text(tmp_path):
    """Each hostile text in a comment, in a ``//`` comment and as a string literal: gcc -Wall
    -Wextra -Werror compiles it, the program prints the text's bytes and runs no command."""
    lines = ["#include <stdio.h>", "#include <string.h>"]
    for k, text in enumerate(HOSTILE_C):
        lines += [f"/* {c_comment(text)} */", f"// {c_comment(text)}", f"static const char s{k}[] = {c_string(text)};"]
    lines += ["int main(void) {"]
    lines += [f"  fwrite(s{k}, 1, sizeof s{k} - 1, stdout); putchar(1);" for k in range(len(HOSTILE_C))]
    lines += ["  return 0;", "}"]
    src = tmp_path / "t.c"
    src.write_text("\n".join(lines) + "\n", encoding="utf-8")
    proc = subprocess.run(["gcc", *CFLAGS, "-trigraphs", "-o", str(tmp_path / "t"), str(src)], capture_output=True, text=True)
    assert proc.returncode == 0 and not proc.stderr, proc.stderr
    printed = subprocess.run([str(tmp_path / "t")], capture_output=True, cwd=tmp_path, check=True).stdout
    assert printed.split(b"\1")[:-1] == [t.encode("utf-8") for t in HOSTILE_C]
    assert not (tmp_path / MARK).exists()


_LATEX_DECODE = {r"\backslash{}": "\\", r"\{": "{", r"\}": "}", r"\$": "$", r"\&": "&", r"\#": "#", r"\%": "%", r"\_": "_"}
_LATEX_DECODE |= {r"\hat{}": "^", r"\sim{}": "~"}
_LATEX_TOKEN = re.compile(r"\\text\{([^\\{}$&#%_^~]*)\}|" + "|".join(map(re.escape, _LATEX_DECODE)))


def _unlatex(tex: str) -> str:
    """:func:`latex_text`'s text back, asserting it is made only of its tokens."""
    out, pos = [], 0
    while pos < len(tex):
        m = _LATEX_TOKEN.match(tex, pos)
        assert m, f"not a token of latex_text at {pos}: {tex[pos:]!r}"
        out.append(m.group(1) if m.group(1) is not None else _LATEX_DECODE[m.group(0)])
        pos = m.end()
    return "".join(out)


def _balanced(tex: str) -> bool:
    depth, k = 0, 0
    while k < len(tex):
        if tex[k] == "\\":
            k += 2
            continue
        depth += {"{": 1, "}": -1}.get(tex[k], 0)
        if depth < 0:
            return False
        k += 1
    return depth == 0


@settings(max_examples=400, deadline=None)
@given(st.text())
def test_latex_text_never_lets_a_brace_or_a_special_character_through(text):
    out = latex_text(text)
    assert _balanced(out)
    assert re.search(r"(?<!\\)[$&#%^_~]", out) is None
    control = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")
    assert _unlatex(out) == control.sub(" ", text)


def test_labels_in_a_designs_latex_are_escaped():
    """An objective's label from Python reaches the notebook's LaTeX of the objective and the controller."""
    x1, x2 = sp.symbols("x1 x2", real=True)
    obj = S.Objective(x1**2 + x2**2 - 1, 2, label="a}b$c\\end{aligned}")
    assert objective_latex(obj).startswith(r"$$\text{a}\}\text{b}\$\text{c}\backslash{}\text{end}\{\text{aligned}\}:\; f(z)")
    tex = controller_latex(S.derive(S.Region((obj,), "r")))
    assert _balanced(tex[2:-2]) and tex.count(r"\end{aligned}") == 1
    assert r"\;\text{(a}\}\text{b}\$\text{c}\backslash{}\text{end}\{\text{aligned}\}\text{)}" in tex


_MD_SPECIAL = "\\`*[]<>#|~$&!"


def _unmarkdown(md: str) -> str:
    return re.sub(r"\\(.)", r"\1", md)


@settings(max_examples=400, deadline=None)
@given(st.text())
def test_markdown_text_escapes_every_markup_character_and_stays_on_one_line(text):
    out = markdown_text(text)
    assert not re.search(r"[\r\n\u2028\u2029]", out)
    k = 0
    while k < len(out):
        if out[k] == "\\":
            k += 2
            continue
        assert out[k] not in _MD_SPECIAL, (out, k)
        if out[k] == "_":  # an unescaped _ only inside a word, where it opens no emphasis
            assert 0 < k < len(out) - 1 and out[k - 1].isalnum() and out[k + 1].isalnum(), (out, k)
        k += 1
    assert not re.match(r"\s*([-+=]|\d+[.)])", out)
    assert _unmarkdown(out) == re.sub(r"[\r\n\u2028\u2029]+", " ", text)


def test_a_detail_with_markup_stays_in_its_table_cell():
    check = Check(
        "model_structure", "passed", None, None, detail="f1 (a | b) is **bold**\n| injected | row |\n<script>x</script> `c`"
    )
    table = markdown_table([check]).splitlines()
    assert len(table) == 3
    assert table[2] == (
        r"| `model_structure` | passed |  |  | f1 (a \| b) is \*\*bold\*\* \| injected \| row \| "
        r"\<script\>x\</script\> \`c\` |"
    )


# ---- what reaches generated C ----


@pytest.fixture(scope="module")
def circle_design():
    sc = load_scenario("paper-circle")
    return cg.build(sc.controller, sc.gains)


def _make_runs_nothing(tmp_path: Path, files: dict[str, str]) -> str:
    out = tmp_path / "ctrl"
    out.mkdir()
    for fname, text in files.items():
        (out / fname).write_text(text, encoding="utf-8")
    proc = subprocess.run(["make", "-C", str(out), "-s", "run"], capture_output=True, text=True, cwd=out)
    assert proc.returncode == 0 and "warning" not in proc.stderr.lower(), proc.stdout + proc.stderr
    assert not (out / MARK).exists() and not (tmp_path / MARK).exists(), "the name's command ran"
    return proc.stdout


def test_an_exported_controller_holds_a_hostile_name_as_comment_text(tmp_path, circle_design):
    """export_sources takes any name (Python's, a replaced Scenario's): it is the comment's text."""
    files = export_sources(circle_design, 12, C_INJECTION_LINES)
    assert "u: " in _make_runs_nothing(tmp_path, files)
    for fname in ("swarmshape_controller.c", "swarmshape_controller.h"):
        assert "\n#define PWN" not in files[fname] and c_comment(C_INJECTION_LINES) in files[fname]


def test_a_hostile_parameter_name_from_python_reaches_the_header_escaped(tmp_path):
    """A model built in Python names its parameters freely; the header lists them in a comment."""
    x1, x2 = sp.symbols("x1 x2", real=True)
    evil = sp.Symbol(C_INJECTION, real=True)
    b = sp.Symbol("b", real=True)
    model = S.model_from_matrices("m", 2, {C_INJECTION: 1.0, "b": 0.5}, evil * sp.eye(2), b * sp.eye(2), sp.zeros(2, 1))
    sc = Scenario.from_region(S.Region((S.Objective(x1**2 + x2**2 - 2.25, 2),), "c"), count=4, model=model)
    files = export_sources(cg.build(sc.controller, sc.gains), 12, sc.name)
    assert "u: " in _make_runs_nothing(tmp_path, files)
    assert c_comment(C_INJECTION) in files["swarmshape_controller.h"]


def test_a_hostile_toml_name_writes_no_export(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "s.toml").write_text(toml_text({"name": C_INJECTION, **BASE}), encoding="utf-8")
    assert main(["codegen", "s.toml", "--out", "c"]) == 2
    _one_line_refusal(capsys, "name: expected a short label")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]
