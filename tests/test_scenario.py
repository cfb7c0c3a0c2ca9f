"""Scenario files: the built-ins, the format, and every malformed case (one-line errors)."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
import swarmshape.symbolic as S
import sympy as sp

from swarmshape import BUILTIN_SCENARIOS, ScenarioError, apply_override, load_scenario, parse_scenario

EGG = """
name = "egg"
dimension = 2
[path]
x = ["t", "2*sin(t)"]
[constants]
a = 1.2
[[objective]]
expr = "x1**2/a**2 + x2**2 - 1"
k = 0.5
offset = [0.0, 0.0]
[motion]
angle = "0.2*t"
scale = "1"
[robots]
count = 10
model = "mass-damper"
mass = 1.0
damping = 0.5
estimate = [0.5, 0.0]
initial = "inside"
initial_velocity = "zero"
seed = 0
[controller]
Ks = 30
kp = 1
kij = 1
gamma = 150
alpha = 70
L = 0.05
r = 0.3
rN = 0.6
[simulation]
duration = 20
"""


def egg() -> dict:
    return tomllib.loads(EGG)


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtins_reproduce_the_paper_settings(name):
    sc = load_scenario(name)
    assert sc.count == 100 and sc.dimension == 2
    assert sc.model.name == "mass-damper" and sc.model.true_values == (1.0, 0.5)
    assert sc.estimate == (0.5, 0.0)
    g = sc.gains
    assert (g.Ks, g.kp, g.kij, g.gamma, g.alpha, g.L, g.r) == ((30.0,), 1.0, 1.0, 150.0, (70.0,), (0.05,), 0.3)
    assert sc.path.coordinates == (S.TIME, 2 * sp.sin(S.TIME))
    assert sc.initial == ("outside" if name.startswith("paper-circle-outside") else "inside")
    ks = [o.k for o in sc.region.objectives]
    assert ks == ([1.0] if "circle" in name else [0.1, 0.1])


def test_builtin_regions():
    x1, x2 = S.body_symbols(2)
    q = x1**2 + x2**2
    fine = load_scenario("paper-fine-ring").region.objectives
    assert [sp.expand(o.expr) for o in fine] == [sp.Rational(477, 100) ** 2 - q, q - sp.Rational(478, 100) ** 2]
    cres = load_scenario("paper-crescent").region.objectives
    assert sp.expand(cres[0].expr - (q - sp.Rational(49, 16))) == 0
    assert sp.expand(cres[1].expr - (sp.Rational(121, 100) - q)) == 0 and cres[1].offset == (-0.8, -0.8)


def test_egg_loads_with_constants_and_motion():
    sc = parse_scenario(egg(), "egg.toml")
    x1, x2 = S.body_symbols(2)
    assert sp.expand(sc.region.objectives[0].expr - (sp.Rational(25, 36) * x1**2 + x2**2 - 1)) == 0
    assert sc.motion.angle == S.TIME / 5 and sc.motion.rotates and not sc.motion.scales
    assert not sc.motion.feedforward  # the paper's (13) unless asked
    fed = egg()
    fed["motion"]["feedforward"] = True
    assert parse_scenario(fed, "egg.toml").motion.feedforward
    assert sc.alpha.shape == (10,)
    assert sc.controller.regional.xi.shape == (2, 1)


def test_three_dimensional_scenario_with_custom_model(tmp_path):
    text = """
    dimension = 3
    [path]
    x = ["t", "sin(t)", "0.5*t"]
    [region]
    shape = "ellipsoid"
    a = 2.0
    b = 1.5
    c = 1.0
    [robots]
    count = 20
    model = "custom"
    [model]
    name = "heavy"
    parameters = { m = 2.0, b = 0.3, w = 9.81 }
    M = [["m", "0", "0"], ["0", "m", "0"], ["0", "0", "m"]]
    D = [["b", "0", "0"], ["0", "b", "0"], ["0", "0", "b"]]
    g = ["0", "0", "w"]
    """
    path = tmp_path / "heavy.toml"
    path.write_text(text)
    sc = load_scenario(str(path))
    assert sc.name == "heavy" and sc.dimension == 3
    assert [str(p) for p in sc.model.parameters] == ["m", "b", "w"]
    assert sc.estimate == (0.0, 0.0, 0.0)
    assert sc.controller.layered.Y.shape == (3, 3)


def test_initial_positions_from_csv(tmp_path):
    data = egg()
    (tmp_path / "start.csv").write_text("x1,x2\n" + "\n".join(f"{i * 0.1},{-i * 0.1}" for i in range(10)) + "\n")
    data["robots"]["initial"] = "start.csv"
    sc = parse_scenario(data, "egg.toml", base_dir=tmp_path)
    assert isinstance(sc.initial, np.ndarray) and sc.initial.shape == (10, 2)
    assert sc.initial[3].tolist() == pytest.approx([0.3, -0.3])


def _mutate(path: str, value):
    data = egg()
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
    if value is KeyError:
        del node[parts[-1]]
    else:
        node[parts[-1]] = value
    return data


MALFORMED = [
    # (mutation path, value, expected message fragment)
    ("controler", {"kp": 1}, r"unknown key 'controler' \(did you mean 'controller'\?\)"),
    ("controller.kpp", 1, r"unknown key 'controller.kpp' \(did you mean 'kp'\?\)"),
    ("robots.cuont", 3, r"unknown key 'robots.cuont' \(did you mean 'count'\?\)"),
    ("dimension", KeyError, r"dimension: required key missing"),
    ("objective.0.expr", KeyError, r"objective\[1\].expr: required key missing"),
    ("dimension", 4, r"dimension: expected an integer >= 2 and <= 3, got 4"),
    ("dimension", "2", r"dimension: expected an integer, got '2'"),
    ("controller.kp", 0, r"controller.kp: expected a number > 0, got 0"),
    ("controller.gamma", -150, r"controller.gamma: expected a number > 0, got -150"),
    ("controller.kij", float("nan"), r"controller.kij: expected a finite number, got nan"),
    (
        "controller.alpha",
        float("inf"),
        r"controller.alpha: expected a finite number, got inf \(TOML reads a number beyond ±1\.8e308 as inf\)",
    ),
    ("controller.Ks", [30, 30, 30], r"controller.Ks: expected 1 number or a list of 2 numbers"),
    ("controller.alpha", [70, 70], r"controller.alpha: expected 1 number or a list of 10 numbers"),
    ("controller.L", "0.05", r"controller.L: expected a number, got '0.05'"),
    ("controller.rN", 0.3, r"controller.rN: expected a number > controller.r = 0.3, got 0.3"),
    ("controller.rN", 0.1, r"controller.rN: expected a number > controller.r"),
    ("robots.count", 0, r"robots.count: expected an integer >= 1"),
    ("robots.count", -5, r"robots.count: expected an integer >= 1"),
    ("robots.count", 2.5, r"robots.count: expected an integer, got 2.5"),
    ("robots.count", True, r"robots.count: expected an integer, got True"),
    ("robots.estimate", [0.5], r"robots.estimate: expected a list of 2 numbers"),
    ("robots.model", "mass-dampr", r"robots.model: expected one of .* \(did you mean 'mass-damper'\?\)"),
    ("robots.initial", "sideways", r"robots.initial: expected 'inside', 'outside' or a .csv file"),
    ("robots.initial_velocity", "fast", r"robots.initial_velocity: expected one of 'zero', 'path'"),
    ("robots.seed", -1, r"robots.seed: expected an integer >= 0"),
    ("robots.mass", -1.0, r"robots.mass: expected a number > 0"),
    ("objective.0.offset", [0.0], r"objective\[1\].offset: expected a list of 2 numbers, got \[0.0\]"),
    ("objective.0.offset", [0.0, 0.0, 0.0], r"objective\[1\].offset: expected a list of 2 numbers"),
    ("objective.0.k", 0, r"objective\[1\].k: expected a number > 0, got 0"),
    ("objective.0.expr", "x1**2 + x3**2 - 1", r"objective\[1\].expr: unknown name 'x3'"),
    ("objective.0.expr", "x1**2 + 1", r"region: expected a non-empty interior"),
    ("objective.0.expr", "x1 - 1", r"region: expected a bounded region"),
    # leaves at x1 ≈ -1.1 and is inside again from x1 ≈ -5 on: each ray's first exit is not enough
    ("objective.0.expr", "x1**2 + 2*x2**2 + 0.2*x1**3 - 1.5", r"region: expected a bounded region, got one that is inside again"),
    ("objective.0.expr", "Abs(x1) + x2**2 - 1", r"objective\[1\].expr: expected continuous first partials"),
    (
        "objective.0.expr",
        "__import__('os').system('true')",
        r"objective\[1\].expr: a call of anything but a listed function is not allowed",
    ),
    ("path.x", ["t"], r"path.x: expected a list of 2 expressions in t"),
    ("path.x", ["t", "x1"], r"path.x\[2\]: unknown name 'x1'"),
    ("motion.angle", "E*t", r"motion.angle: unknown name 'E'"),
    ("motion.scale", "-1", r"motion.scale: expected a positive scale"),
    ("motion.axis", [0, 0, 1], r"motion.axis: expected no axis in 2D"),
    ("motion.feedforward", "yes", r"motion.feedforward: expected true or false, got 'yes'"),
    ("motion.feedforward", 1, r"motion.feedforward: expected true or false, got 1"),
    ("constants.lambda", 1.0, r"constants.lambda: expected an ASCII identifier that is not a Python keyword"),
    ("constants.x1", 1.0, r"constants.x1: expected a name other than t, x1"),
    ("constants.a", "1.2", r"constants.a: expected a number, got '1.2'"),
    ("simulation.duration", 0, r"simulation.duration: expected a number > 0"),
    ("simulation.steps", 10, r"unknown key 'simulation.steps'"),
    ("simulation.min_step", 0, r"simulation.min_step: expected a number > 0"),
    # the duration here is 20 s: a floor at or above it leaves no step above the floor
    ("simulation.min_step", 20, r"simulation.min_step: expected a number < simulation.duration = 20, got 20"),
    ("simulation.rtol", 1, r"simulation.rtol: expected a number > 0 and < 1 \(a relative tolerance\), got 1"),
    ("region", {"shape": "circel"}, r"region.shape: expected one of .* \(did you mean 'circle'\?\)"),
    ("region", {"shape": "circle", "radus": 1.0}, r"unknown key 'region.radus' \(did you mean 'radius'\?\)"),
    ("region", {"shape": "circle", "radius": -1.0}, r"region.radius: expected a number > 0"),
    ("region", {"shape": "ring", "inner": 2.0, "outer": 1.0}, r"region.inner: expected a number < ring.outer"),
    ("region", {"shape": "ball"}, r"region.shape: expected a shape of dimension 2"),
    ("region", {"radius": 1.0}, r"region.shape: required key missing"),
]


@pytest.mark.parametrize(("path", "value", "match"), MALFORMED, ids=[m[0] + ":" + str(m[1])[:20] for m in MALFORMED])
def test_malformed_scenarios_give_one_line_errors(path, value, match):
    data = _mutate(path, value)
    with pytest.raises(ScenarioError, match=match) as info:
        parse_scenario(data, "egg.toml")
    msg = str(info.value)
    assert msg.startswith("egg.toml: ") and "\n" not in msg


def test_missing_region():
    data = egg()
    del data["objective"]
    with pytest.raises(ScenarioError, match=r"region: required key missing"):
        parse_scenario(data, "egg.toml")


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (
            "1,2\n3,4\n",
            r"expected 10 rows of 2 numbers in start.csv, one per robot \(robots.count = 10, which --robots sets\), got 2 rows",
        ),
        ("\n".join(["1,2,3"] * 10), r"expected 2 columns in start.csv line 1 \(robot 1\), got 3"),
        ("\n".join(["1,2"] * 9 + ["1,abc"]), r"expected a number in start.csv line 10 \(robot 10\) column 2, got 'abc'"),
        ("\n".join(["1,2"] * 9 + ["1,nan"]), r"expected a finite number in start.csv line 10 \(robot 10\) column 2"),
        # the file's line is said, counted with the header, and the robot
        ("x1,x2\n# start\n" + "\n".join(["1,2"] * 9 + ["1,abc"]), r"in start.csv line 12 \(robot 10\) column 2, got 'abc'"),
        # a header of other names, or of too few columns, is said as one, not as "got 11 rows"
        ("y1,y2\n" + "\n".join(["1,2"] * 10), r"expected the header x1,x2 \(or none\) in start.csv for 2D positions, got y1,y2"),
        (
            "x1,x2,x3\n" + "\n".join(["1,2,3"] * 10),
            r"expected the header x1,x2 \(or none\) in start.csv for 2D positions, got x1,x2,x3",
        ),
        ("\n".join(["1,2,3"] * 11), r"expected 2 columns in start.csv line 1 \(robot 1\), got 3"),  # columns said before rows
        ("x1,x2\n" + "\n".join(f"{k},2" for k in range(10)), None),  # the header is skipped
        ("\ufeffx1,x2\n" + "\n".join(f"{k},2" for k in range(10)), None),  # behind a byte-order mark too (as Excel writes a CSV)
        # two robots at one point are refused (their pair force has no direction)
        (
            "x1,x2\n" + "\n".join(f"{k % 9},2" for k in range(10)),
            r"expected distinct positions, got start.csv line 2 \(robot 1\) and line 11 \(robot 10\) equal",
        ),
        (
            "abc,2\n" + "\n".join(["1,2"] * 9),
            r"expected a number in start.csv line 1 \(robot 1\) column 1, got 'abc'",
        ),  # not a header
    ],
)
def test_bad_csv(tmp_path, content, match):
    (tmp_path / "start.csv").write_text(content)
    data = egg()
    data["robots"]["initial"] = "start.csv"
    if match is None:
        assert parse_scenario(data, "egg.toml", base_dir=tmp_path).count == 10
    else:
        with pytest.raises(ScenarioError, match=match):
            parse_scenario(data, "egg.toml", base_dir=tmp_path)
    data["robots"]["initial"] = "missing.csv"
    with pytest.raises(ScenarioError, match="cannot read"):
        parse_scenario(data, "egg.toml", base_dir=tmp_path)


def test_custom_model_errors():
    base = egg()
    base["robots"] = {"model": "custom", "count": 10}
    base["model"] = {"parameters": {"m": 1.0, "b": 0.5}, "M": [["m", "0"], ["0", "m"]], "D": [["b", "0"], ["0", "b"]]}
    parse_scenario(copy.deepcopy(base), "egg.toml")
    cases = [
        ({"M": [["m**2", "0"], ["0", "m"]]}, r"expected a model linear in the parameters m, b, got the term m\*\*2\*xddot_r1"),
        ({"M": [["m", "0"]]}, r"model.M: expected a 2x2 list of lists of expressions"),
        ({"D": [["b*v1", "0"], ["0", "b"]]}, r"model.D: unexpected symbols xdot_i1"),
        ({"g": ["0", "9.81"]}, r"parameter-free term 981/100"),
        ({"parameters": {"lambda": 1.0}}, r"model.parameters.lambda: expected an ASCII identifier"),
        ({"inertia": 1}, r"unknown key 'model.inertia'"),
    ]
    for change, match in cases:
        data = copy.deepcopy(base)
        data["model"].update(change)
        with pytest.raises(ScenarioError, match=match):
            parse_scenario(data, "egg.toml")
    data = copy.deepcopy(base)
    del data["model"]
    with pytest.raises(ScenarioError, match=r"model: required key missing"):
        parse_scenario(data, "egg.toml")


def test_unknown_builtin_name_suggests(tmp_path):
    with pytest.raises(ScenarioError, match=r"did you mean 'paper-circle'"):
        load_scenario("paper-circel")
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(str(tmp_path / "nope.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("dimension = [")
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario(str(bad))
    # a key given twice is said with its line and as a key given twice, not only "Cannot overwrite a value"
    bad.write_text("dimension = 2\n[controller]\nalpha = 70\nkp = 1\nalpha = 50\n")
    with pytest.raises(
        ScenarioError, match=r"bad.toml: invalid TOML at line 5, 'alpha = 50': Cannot overwrite a value \(a key given twice"
    ):
        load_scenario(str(bad))
    bad.write_bytes(b"\xff\xfe")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(str(bad))


def test_overrides():
    sc = load_scenario("paper-circle", ["controller.alpha=50", "robots.count=7", "simulation.duration=2.5"])
    assert sc.gains.alpha == (50.0,) and sc.count == 7 and sc.duration == 2.5
    sc = load_scenario("paper-crescent", ["objective.2.k=0.5"])
    assert [o.k for o in sc.region.objectives] == [0.1, 0.5]
    with pytest.raises(ScenarioError, match=r"unknown key 'controller.alfa'"):
        load_scenario("paper-circle", ["controller.alfa=50"])
    with pytest.raises(ScenarioError, match="expected KEY=VALUE"):
        load_scenario("paper-circle", ["controller.alpha"])
    with pytest.raises(ScenarioError, match=r"expected an index 1..2"):
        load_scenario("paper-crescent", ["objective.3.k=1"])
    raw = {"a": {"b": 1}}
    apply_override(raw, "a.c=[1, 2]")
    assert raw == {"a": {"b": 1, "c": [1, 2]}}


@pytest.mark.parametrize(
    ("key", "parts"),
    [("controller.alpha", ("controller", "alpha")), (" objective.2.k ", ("objective", "2", "k")), ("name", ("name",))],
)
def test_one_key_grammar_for_set_and_vary(key, parts):
    from swarmshape import campaign as cp
    from swarmshape.scenario import split_key

    assert split_key(key) == parts
    assert cp.parse_vary(f"{key}=1,2").key == key.strip()


@pytest.mark.parametrize("key", ["1.k", "controller..alpha", "controller.al-pha", "controller.", "__import__('os')", ""])
def test_malformed_keys_are_refused_by_set_and_vary_alike(key):
    from swarmshape import campaign as cp
    from swarmshape.scenario import split_key

    with pytest.raises(ScenarioError, match=r"^--set: expected a dotted key such as controller.alpha, got "):
        split_key(key)
    with pytest.raises(cp.CampaignError, match=r"^--vary: expected a dotted key such as controller.alpha, got "):
        cp.parse_vary(f"{key}=1,2")


def test_one_toml_value_parser_for_set_and_vary():
    from swarmshape import campaign as cp
    from swarmshape.scenario import parse_toml_value

    cases = {"50": 50, "0.5": 0.5, " [1, 2] ": [1, 2], "true": True, "'a b'": "a b", "circle": "circle", "": ""}
    assert {t: parse_toml_value(t) for t in cases} == cases
    assert type(parse_toml_value("50")) is int
    assert cp.parse_vary("name=circle,'a b',7").values == (("circle", "circle"), ("'a b'", "a b"), ("7", 7))


EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize(
    ("sets", "said"),
    [
        (
            ["controller.alpha=abc"],
            "controller.alpha: expected a number, got 'abc' (set on the command line: controller.alpha=abc)",
        ),
        (["objective.1.k=0"], "objective[1].k: expected a number > 0, got 0 (set on the command line: objective.1.k=0)"),
        (
            ["robots.count=2", "controller.alpha=[1,2,3]"],
            "controller.alpha: expected 1 number or a list of 2 numbers, got [1, 2, 3] (set on the command line: controller.alpha=[1,2,3])",
        ),
        # an unknown key is the --set's own: said as such, not as "with the command line's ...; the scenario alone is accepted"
        (
            ["simulation.rtoll=1e-3"],
            "unknown key 'simulation.rtoll' (did you mean 'rtol', 'atol'?) (set on the command line: simulation.rtoll=1e-3)",
        ),
        (["nonsense.x=1"], "unknown key 'nonsense' (set on the command line: nonsense.x=1)"),
    ],
)
def test_a_refused_value_from_the_command_line_is_said_to_come_from_there(sets, said):
    # the file is not at fault: the error says which --set gave the value (not the file's)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(EXAMPLES / "egg.toml"), sets)
    assert str(info.value) == f"{EXAMPLES / 'egg.toml'}: {said}"


@pytest.mark.parametrize(
    ("sets", "said"),
    [
        (["controller.r=0.7"], "controller.rN: expected a number > controller.r = 0.7, got 0.6"),
        (["objective.1.expr=x1**2"], "region: expected a non-empty interior"),
        (["robots.count=4"], None),  # egg's alpha is one number: nothing to refuse
    ],
)
def test_a_refusal_of_how_keys_fit_together_names_the_command_lines_values(sets, said):
    # r raised above the file's r_N, or an objective that leaves the region empty, is not the
    # file's fault alone: the refusal names the command line's values.
    if said is None:
        load_scenario(str(EXAMPLES / "egg.toml"), sets)
        return
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(EXAMPLES / "egg.toml"), sets)
    msg = str(info.value)
    assert msg.startswith(f"{EXAMPLES / 'egg.toml'}: {said}"), msg
    assert msg.endswith(f"(with the command line's {sets[0]}; the scenario alone is accepted)"), msg


def test_a_refused_value_of_the_file_is_the_files_whatever_else_was_set(tmp_path):
    bad = tmp_path / "egg.toml"
    bad.write_text((EXAMPLES / "egg.toml").read_text().replace("alpha = 70", "alpha = [70, 70, 70]"))
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(bad), ["robots.count=2", "controller.gamma=150"])
    assert str(info.value) == f"{bad}: controller.alpha: expected 1 number or a list of 2 numbers, got [70, 70, 70]"


@pytest.mark.parametrize(
    ("path", "why"),
    [
        ('["t", "1/t"]', "got a singularity of 1/t at t = 0 s"),
        ('["t", "log(t)"]', "got a singularity of log(t) at t = 0 s"),
        ('["t", "sqrt(t - 1)"]', "got a complex value at t = 0 s"),  # sampled: SymPy finds no singularity
        ('["t", "1/(t - 10)"]', "got a singularity of 1/(t - 10) at t = 10 s"),
        # between the sampled times (20 s every 0.2 s: 1.0 and 1.2), found by SymPy
        ('["t", "1/(t - 1.1)"]', "got a singularity of 1/(t - 11/10) at t = 1.1 s"),  # numbers are read as exact rationals
        ('["t", "tan(t)"]', "got a singularity of tan(t) at t = 1.5708 s"),  # π/2
    ],
)
def test_a_path_undefined_during_the_run_is_refused_at_load(path, why):
    # path.x = ["t", "1/t"] is refused at load, not a traceback of `simulate` or `codegen`.
    with pytest.raises(ScenarioError) as info:
        load_scenario("paper-circle", [f"path.x={path}"])
    msg = str(info.value)
    assert msg.startswith("paper-circle: path.x: expected a path and motion defined, real and finite for t in [0, 20] s")
    assert why in msg and "\n" not in msg
    load_scenario("paper-circle", ['path.x=["cos(t)", "sin(t)"]'])  # defined everywhere: accepted


def test_an_outside_start_where_the_objective_is_undefined_is_one_line(tmp_path):
    # log(x1 + 1.2) is undefined behind the region, where robots.initial = "outside" places
    # them: one line, not a ValueError's traceback.
    from swarmshape.sim import initial

    with pytest.warns(UserWarning, match="not defined beyond x1 \\+ 6/5 = 0"):  # said at load, the run goes on
        sc = load_scenario(str(EXAMPLES / "egg.toml"), ["objective.1.expr=x1**2 + x2**2 - 1 - log(x1 + 1.2)", "robots.count=6"])
    with pytest.raises(S.RegionError, match=r"^robots.initial: expected a region with room outside it on its -x1 side"):
        initial.outside(sc.region, 6, 0.3, np.random.default_rng(0))
