"""The safe expression parser: what it builds, and every class of input it refuses."""

from __future__ import annotations

import pytest
import sympy as sp
from hypothesis import given
from hypothesis import strategies as st
from swarmshape.symbolic import ExpressionError, body_symbols, parse_expression
from swarmshape.symbolic.expr import TIME

X1, X2 = body_symbols(2)
NAMES = {"x1": X1, "x2": X2, "t": TIME, "a": sp.Rational(6, 5)}


def test_builds_the_tree_it_describes():
    # "x1**2/a**2 + x2**2 - 1" with a = 1.2 = 6/5 is x1² · 25/36 + x2² − 1, exactly.
    got = parse_expression("x1**2/a**2 + x2**2 - 1", NAMES)
    assert sp.expand(got - (sp.Rational(25, 36) * X1**2 + X2**2 - 1)) == 0


def test_float_literals_are_exact_rationals():
    assert parse_expression("1.5**2", NAMES) == sp.Rational(9, 4)
    assert parse_expression("0.3", NAMES) == sp.Rational(3, 10)
    assert parse_expression(0.8, NAMES) == sp.Rational(4, 5)


def test_functions_and_unary_minus():
    got = parse_expression("-sin(t) + atan2(x2, x1) + Abs(x1) + Max(x1, x2, 0) + sqrt(x1**2)", NAMES)
    want = -sp.sin(TIME) + sp.atan2(X2, X1) + sp.Abs(X1) + sp.Max(X1, X2, 0) + sp.sqrt(X1**2)
    assert sp.simplify(got - want) == 0
    assert parse_expression("pi", NAMES) == sp.pi


@pytest.mark.parametrize(
    ("text", "reads"),
    [("x1**2 + x2** - 1", "x2**(-1)"), ("x1** - a**2", "x1**(-(a**2))"), ("x1**+ 2", "x1**(+2)")],
)
def test_a_sign_apart_from_its_operand_after_a_power_is_a_missing_exponent(text, reads):
    # Python reads "x2** - 1" as x2**(-1): a shape x1² + 1/x2 where x1² + x2² − 1 was meant
    with pytest.raises(ExpressionError, match=r"region\.f: expected an exponent after \*\*") as err:
        parse_expression(text, NAMES, field="region.f")
    assert f"reads as {reads}" in str(err.value)


@pytest.mark.parametrize(
    ("text", "said"),
    [
        # the column is the operator's or comma's, counted from 1 in the text as written
        ("x1^2 + x2^2 - 1", "the operator ^ (BitXor) is not allowed (col 3); write a power with **: 'x1**2 + x2**2 - 1'"),
        ("(x1 + 1)^2", "(col 9); write a power with **: '(x1 + 1)**2'"),
        ("x1**2 + x2**2 - 1,", "a comma (a tuple) is not allowed (col 18)"),
        ("x1**2 + x2**2 - 1 <= 0", "a comparison is not allowed (col 19); write the objective f alone"),
        ("x1 % 2", "the operator Mod is not allowed (col 4)"),
        (
            "x1**2 + x2**2 -- 1",
            "expected one operator at col 15, got '--', which reads as '+'; write + if that is meant, or - (-1)",
        ),
        ("x1 +- (x2 + 1)", "got '+-', which reads as '-'; write - if that is meant, or + (-(x2 + 1))"),
    ],
)
def test_a_refusal_points_at_the_operator_and_says_what_to_write(text, said):
    with pytest.raises(ExpressionError) as err:
        parse_expression(text, NAMES, field="objective[1].expr")
    assert str(err.value).startswith("objective[1].expr: ") and said in str(err.value), str(err.value)


def test_a_sign_after_an_operator_with_a_space_between_is_the_sign_it_says():
    # "x1 - -1" and "x1 - (-1)" are x1 + 1 as written: only two operators side by side are refused
    assert parse_expression("x1 - -1", NAMES) == X1 + 1
    assert parse_expression("x1 - (-1)", NAMES) == X1 + 1
    assert parse_expression("x1 * -x2", NAMES) == -X1 * X2


def test_a_negative_exponent_written_as_such_is_one():
    assert parse_expression("x1**-1", NAMES) == 1 / X1
    assert parse_expression("x1 ** -2 + x2**(-1)", NAMES) == X1**-2 + 1 / X2


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("x1.__class__", "Attribute syntax is not allowed"),
        ("().__class__.__base__", "not allowed"),
        ("x1[0]", "Subscript syntax"),
        ("lambda: 1", "Lambda syntax"),
        ("'abc'", "literal 'abc'"),
        ("[x1 for x1 in (1, 2)]", "ListComp syntax"),
        ("x1 if x2 else 0", "'if ... else' is not allowed"),
        ("x1 < 2", "a comparison is not allowed"),
        ("x1 // 2", "FloorDiv"),
        ("x1 @ x2", "MatMult"),
        ("sin(x=1)", "keyword argument"),
        ("sin(*x1)", "starred argument"),
        ("sin", "must be called"),
        ("foo(x1)", "unknown function 'foo'"),
        ("atan2(x1)", "atan2 takes 2 argument"),
        ("x1 +", "expected a valid expression"),
        ("", "empty string"),
        ("True", "literal True"),
        ("1j", "literal 1j"),
        ("1e999", "finite"),
        ("1/0", "division by zero"),
        ("log(0)", "real, finite"),
        ("sqrt(-1)", "real, finite"),
        ("x1**1000", "exponent of magnitude at most 100"),
        ("9**99**99", "exponent of magnitude"),
        ("(10**100)**50", "exceeds 1e400"),
        ("\uff58" + "1", "ASCII characters only"),  # fullwidth x: NFKC would make it x1
        ("x\u0131", "ASCII characters only"),  # dotless i
        ("x" + "\u0430", "ASCII"),  # Cyrillic a
        ("(" * 100 + "x1" + ")" * 100, "nesting depth"),
        ("x1+" * 2000 + "x1", "at most 4000 characters"),
        ("-" * 3000 + "x1", "nesting depth|syntax nodes"),
    ],
)
def test_refused_inputs_name_the_field(text, match):
    with pytest.raises(ExpressionError, match=match) as info:
        parse_expression(text, NAMES, field="objective[1].expr")
    assert str(info.value).startswith("objective[1].expr: ")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("name", ["E", "N", "S", "I", "beta", "gamma", "Q", "O", "zeta", "oo", "nan"])
def test_names_sympy_would_capture_are_errors_unless_declared(name):
    with pytest.raises(ExpressionError, match=f"unknown name '{name}'"):
        parse_expression(f"x1 + {name}", NAMES)
    declared = sp.Symbol(name)
    assert parse_expression(f"x1 + {name}", {**NAMES, name: declared}) == X1 + declared


def test_lambda_keyword_is_a_syntax_error_not_a_symbol():
    with pytest.raises(ExpressionError):
        parse_expression("x1 + lambda", NAMES)


def test_import_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    payloads = [
        f"__import__('os').system('touch {marker}')",
        f"__import__('pathlib').Path('{marker}').touch()",
        f"exec(\"open('{marker}', 'w')\")",
        f"eval(\"open('{marker}', 'w')\")",
        f"open('{marker}', 'w')",
    ]
    for text in payloads:
        with pytest.raises(ExpressionError):
            parse_expression(text, NAMES)
    assert not marker.exists()


def test_non_string_input():
    with pytest.raises(ExpressionError, match="expected an expression string or a number"):
        parse_expression(["x1"], NAMES)
    with pytest.raises(ExpressionError, match="expected an expression string or a number"):
        parse_expression(True, NAMES)


# Random expression trees: render to text, parse, compare with the tree built directly.
_leaves = st.one_of(
    st.sampled_from([("x1", X1), ("x2", X2), ("t", TIME)]),
    st.integers(0, 50).map(lambda k: (str(k), sp.Integer(k))),
    st.sampled_from([("0.5", sp.Rational(1, 2)), ("2.25", sp.Rational(9, 4)), ("1e-3", sp.Rational(1, 1000))]),
)


def _extend(children):
    binary = st.tuples(st.sampled_from(["+", "-", "*"]), children, children).map(
        lambda t: (f"({t[1][0]}) {t[0]} ({t[2][0]})", {"+": sp.Add, "-": lambda a, b: a - b, "*": sp.Mul}[t[0]](t[1][1], t[2][1]))
    )
    power = st.tuples(children, st.integers(0, 4)).map(lambda t: (f"({t[0][0]})**{t[1]}", t[0][1] ** t[1]))
    funcs = st.tuples(st.sampled_from(["sin", "cos", "exp", "tanh"]), children).map(
        lambda t: (f"{t[0]}({t[1][0]})", getattr(sp, t[0])(t[1][1]))
    )
    neg = children.map(lambda c: (f"-({c[0]})", -c[1]))
    return st.one_of(binary, power, funcs, neg)


@given(st.recursive(_leaves, _extend, max_leaves=12))
def test_random_trees_round_trip(pair):
    """Property: parsing the rendered text of a random tree gives that tree."""
    text, tree = pair
    assert parse_expression(text, NAMES) == tree
