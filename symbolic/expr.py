"""Safe parsing of expression strings into SymPy trees.

User strings never reach ``eval``, ``sympify`` or ``parse_expr`` (each of them runs
Python code).  A string is parsed with :mod:`ast` and every node is checked against an
allowlist: numbers, declared names, ``+ - * / **``, unary minus and calls to a fixed set
of functions.  The SymPy tree is then built node by node.  Size limits (length, nesting
depth, exponent magnitude) are checked before any work that could grow with them, and the
built tree's polynomial degree and expanded size are bounded before anything expands it
(:func:`expansion_bound`); a constant beyond a float's range is refused where it is read.
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Mapping

import sympy as sp

from .errors import ExpressionError
from .smooth import DEFAULT_SHARPNESS, smooth_max, smooth_min, stable_log_sum_exp

MAX_LENGTH = 4000
MAX_DEPTH = 60
MAX_NODES = 2000
#: Largest |exponent| allowed as a literal power, and the largest number of decimal
#: digits a constant power may produce (``10**1000`` is refused, ``x1**100`` allowed).
MAX_EXPONENT = 100
MAX_CONSTANT_DIGITS = 400
#: Largest polynomial degree of an expression (SymPy folds ``(x1**100)**100`` to x1**10000 at
#: once; expanding or factoring such a power, as the radial test does, takes gigabytes), and the
#: most terms its full expansion may have (``(x1 + x2 + 1)**300`` has 45,451).
MAX_DEGREE = 1000
MAX_TERMS = 20_000

FUNCTIONS: dict[str, object] = {
    "sin": sp.sin,
    "cos": sp.cos,
    "tan": sp.tan,
    "asin": sp.asin,
    "acos": sp.acos,
    "atan": sp.atan,
    "atan2": sp.atan2,
    "sinh": sp.sinh,
    "cosh": sp.cosh,
    "tanh": sp.tanh,
    "exp": sp.exp,
    "log": sp.log,
    "sqrt": sp.sqrt,
    "Abs": sp.Abs,
    "abs": sp.Abs,
    "Min": sp.Min,
    "Max": sp.Max,
    "min": sp.Min,
    "max": sp.Max,
    "union": smooth_min,
    "smooth_min": smooth_min,
    "smooth_max": smooth_max,
}
#: The functions that take the keyword ``sharpness`` (a positive number, DEFAULT_SHARPNESS if not given).
SOFT = ("union", "smooth_min", "smooth_max")
ARITY: dict[str, tuple[int, int | None]] = {name: (1, 1) for name in FUNCTIONS}
ARITY.update({"atan2": (2, 2), "Min": (2, None), "Max": (2, None), "min": (2, None), "max": (2, None)})
ARITY.update(dict.fromkeys(SOFT, (2, None)))
CONSTANTS: dict[str, sp.Expr] = {"pi": sp.pi}

_BINOPS = {
    ast.Add: lambda a, b: a + b,
    ast.Sub: lambda a, b: a - b,
    ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b,
}


def _nesting_depth(text: str) -> int:
    """Deepest bracket nesting, or longest run of prefix operators (``---x``)."""
    depth = best = run = 0
    for ch in text:
        if ch in "([":
            depth += 1
            best = max(best, depth)
        elif ch in ")]":
            depth -= 1
        if ch in "+-~":
            run += 1
            best = max(best, run)
        elif not ch.isspace():
            run = 0
    return best


def _shorten(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def parse_expression(
    text: object,
    names: Mapping[str, sp.Expr],
    *,
    field: str = "expression",
) -> sp.Expr:
    """Parse ``text`` into a SymPy expression using only ``names`` and the allowlist.

    Parameters
    ----------
    text
        The expression, e.g. ``"x1**2/a**2 + x2**2 - 1"``.  A plain int or float is
        accepted too and becomes an exact rational.
    names
        The declared names and what they stand for (symbols or numbers).  Only these,
        ``pi`` and the functions in :data:`FUNCTIONS` may appear.
    field
        What the expression is, for error messages (e.g. ``"objective[1].expr"``).

    Returns
    -------
    sympy.Expr
        The expression tree, built node by node (never by ``sympify``).

    Raises
    ------
    ExpressionError
        For anything outside the grammar, naming the field and the offending part.
    """
    if isinstance(text, bool):
        raise ExpressionError(f"{field}: expected an expression string or a number, got {text!r}")
    if isinstance(text, (int, float)):
        return _number(text, field)
    if not isinstance(text, str):
        raise ExpressionError(f"{field}: expected an expression string or a number, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"{field}: expected at most {MAX_LENGTH} characters, got {len(text)}")
    if not text.isascii():
        bad = next(ch for ch in text if not ch.isascii())
        raise ExpressionError(f"{field}: expected ASCII characters only, got {bad!r} (U+{ord(bad):04X})")
    if not text.strip():
        raise ExpressionError(f"{field}: expected an expression, got an empty string")
    depth = _nesting_depth(text)
    if depth > MAX_DEPTH:
        raise ExpressionError(f"{field}: expected nesting depth at most {MAX_DEPTH}, got {depth}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError, MemoryError, RecursionError) as exc:
        msg = exc.msg if isinstance(exc, SyntaxError) else type(exc).__name__
        raise ExpressionError(f"{field}: expected a valid expression, got {_shorten(text)!r} ({msg})") from None
    count = sum(1 for _ in ast.walk(tree))
    if count > MAX_NODES:
        raise ExpressionError(f"{field}: expected at most {MAX_NODES} syntax nodes, got {count}")
    _refuse_misread_signs(tree, text.strip(), field)
    result = stable_log_sum_exp(_Builder(names, field, text.strip()).build(tree.body, 0))
    if result.has(sp.I, sp.zoo, sp.nan, sp.oo, -sp.oo):
        raise ExpressionError(f"{field}: expected a real, finite expression, got {result}")
    degree, terms = expansion_bound(result)
    if degree > MAX_DEGREE:
        raise ExpressionError(
            f"{field}: expected a polynomial degree at most {MAX_DEGREE}, got {_count(degree)} "
            f"(the product of the exponents along nested powers) in {_shorten(text.strip())!r}"
        )
    if terms > MAX_TERMS:
        raise ExpressionError(
            f"{field}: expected at most {MAX_TERMS:,} terms once expanded, got {_count(terms)} in {_shorten(text.strip())!r}"
        )
    _refuse_overflow(result, field)
    return result


def _count(value: float) -> str:
    return f"{value:,.0f}" if value < 1e9 else f"about {value:.3g}"


def expansion_bound(expr: sp.Basic) -> tuple[float, float]:
    """Upper bounds on the polynomial degree of ``expr`` and on the number of terms of its expansion.

    Read off the tree without expanding anything: a symbol has degree 1 and one term, a sum
    the largest degree and the sum of the terms, a product the sum of the degrees and the
    product of the terms, and ``b**p`` for a number p the degree times |p| and, for an
    integer p, the terms of a full expansion of b's m terms, C(m + |p| − 1, |p|).  A
    function's or a symbolic exponent's arguments count as they are (what ``expand``
    expands inside them).  Returns floats (a bound may exceed any integer a float holds).
    """
    memo: dict[sp.Basic, tuple[float, float]] = {}

    def walk(e: sp.Basic) -> tuple[float, float]:
        if e in memo:
            return memo[e]
        if e.is_Symbol:
            out = (1.0, 1.0)
        elif not e.free_symbols:
            out = (0.0, 1.0)
        elif e.is_Add:
            parts = [walk(a) for a in e.args]
            out = (max(d for d, _ in parts), sum(t for _, t in parts))
        elif e.is_Mul:
            parts = [walk(a) for a in e.args]
            out = (sum(d for d, _ in parts), math.prod(t for _, t in parts))
        elif e.is_Pow and e.exp.is_number:
            d, t = walk(e.base)
            p = abs(float(e.exp))
            terms = t
            if e.exp.is_integer and t > 1:
                terms = _binomial(t + p - 1, p)
            out = (d * p, terms)
        else:  # a function, or a power with a symbolic exponent: its arguments as they are
            parts = [walk(a) for a in e.args]
            out = (max(d for d, _ in parts), max(t for _, t in parts))
        memo[e] = out
        return out

    return walk(expr)


def _binomial(n: float, k: float) -> float:
    """C(n, k) for real n >= k >= 0, as a float (inf when it is beyond a float)."""
    if n < 1e6 and float(n).is_integer() and float(k).is_integer():
        return float(math.comb(int(n), int(k)))
    try:
        return math.exp(math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1))
    except OverflowError:
        return math.inf


#: The largest magnitude a float holds.
FLOAT_MAX = 1.7976931348623157e308


def _refuse_overflow(expr: sp.Basic, field: str) -> None:
    """Refuse a constant of ``expr`` (a number, or a part without symbols such as exp(exp(9))) whose
    value is beyond a float's range: every backend evaluates it as a float (lambdify, C, CasADi)."""
    stack = [expr]
    while stack:
        e = stack.pop()
        if e.free_symbols:
            stack.extend(a for a in e.args if isinstance(a, sp.Basic))
            continue
        if _float_value(e) is None:
            raise ExpressionError(
                f"{field}: expected constants within a float's range (|value| <= {FLOAT_MAX:.4g}), got {_shorten(_said(e))}"
            )


def _said(e: sp.Basic) -> str:
    """A constant as a message shows it: a number beyond a float in 4 digits (-1.000e+616), else as written."""
    return sp.sstr(sp.Float(e, 4)) if e.is_Number else sp.sstr(e)


def _float_value(e: sp.Basic) -> float | None:
    """The value of a constant expression in float arithmetic, None when a step overflows (never
    evaluated beyond a float, so exp(exp(exp(exp(9)))) costs four calls); a value that is not real
    in floats (log of a negative number) counts as fine here: :func:`parse_expression` refuses
    complex values itself."""
    try:
        if e.is_Number:
            v = float(e)
        elif e is sp.pi or e is sp.E:
            v = float(e)
        elif e.is_Add:
            v = math.fsum(_checked(_float_value(a)) for a in e.args)
        elif e.is_Mul:
            v = math.prod(_checked(_float_value(a)) for a in e.args)
        elif e.is_Pow:
            base, exp = _checked(_float_value(e.base)), _checked(_float_value(e.exp))
            v = base**exp
            if isinstance(v, complex):
                return 0.0
        elif isinstance(e, sp.Function) and (fn := _MATH.get(type(e).__name__)) is not None:
            v = fn(*(_checked(_float_value(a)) for a in e.args))
        else:
            return 0.0  # not a function this parser builds: left to the later checks
    except _Overflow:
        return None
    except OverflowError:
        return None
    except (ValueError, ZeroDivisionError, TypeError):
        return 0.0
    return v if math.isfinite(v) else None


class _Overflow(Exception):
    pass


def _checked(v: float | None) -> float:
    if v is None:
        raise _Overflow
    return v


_MATH = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "asin": math.asin,
    "acos": math.acos,
    "atan": math.atan,
    "atan2": math.atan2,
    "sinh": math.sinh,
    "cosh": math.cosh,
    "tanh": math.tanh,
    "exp": math.exp,
    "log": math.log,
    "Abs": abs,
    "Min": min,
    "Max": max,
}


def _column_after(text: str, node: ast.AST) -> tuple[int, int]:
    """(line, column), from 1, of the first character after ``node`` that is neither a space nor
    a closing bracket: the operator or comma that follows an operand."""
    lines = text.splitlines() or [""]
    line, col = node.end_lineno - 1, node.end_col_offset
    while line < len(lines):
        rest = lines[line][col:]
        skip = len(rest) - len(rest.lstrip(" \t)]"))
        if skip < len(rest):
            return line + 1, col + skip + 1
        line, col = line + 1, 0
    return node.end_lineno, node.end_col_offset + 1


def _column(text: str, node: ast.AST) -> int:
    """The column, from 1, of what a refusal of ``node`` points at: an operator or comma where
    the node has one after its first operand, else the node's start."""
    first = None
    if isinstance(node, (ast.BinOp, ast.Compare)):
        first = node.left
    elif isinstance(node, ast.BoolOp):
        first = node.values[0]
    elif isinstance(node, ast.Tuple) and node.elts:
        first = node.elts[0]
    elif isinstance(node, ast.IfExp):
        first = node.body
    return _column_after(text, first)[1] if first is not None else getattr(node, "col_offset", 0) + 1


def _operand_text(text: str, node: ast.AST) -> str:
    """The source of an operand, bracketed unless it is a name, number or call."""
    got = ast.get_source_segment(text, node) or "..."
    return got if isinstance(node, (ast.Name, ast.Constant, ast.Call)) else f"({got})"


_SIGNS = {(ast.Add, ast.UAdd): "+", (ast.Add, ast.USub): "-", (ast.Sub, ast.UAdd): "-", (ast.Sub, ast.USub): "+"}


def _refuse_misread_signs(tree: ast.AST, text: str, field: str) -> None:
    """Refuse two spellings Python reads otherwise than a person likely meant:

    - ``y** - 1``, read as y**(-1), where a missing exponent (``y**2 - 1``) is far likelier
      than a sign written apart from its operand; ``y**-1`` and ``y**(-1)`` pass;
    - ``a -- 1`` (two operators side by side), read as a + 1; ``a - -1`` and ``a - (-1)`` pass.
    """
    for node in ast.walk(tree):
        if not isinstance(node, ast.BinOp):
            continue
        sign = node.right
        if not isinstance(sign, ast.UnaryOp) or not isinstance(sign.op, (ast.USub, ast.UAdd)):
            continue
        s = "-" if isinstance(sign.op, ast.USub) else "+"
        if isinstance(node.op, ast.Pow):
            gap = sign.operand.lineno != sign.lineno or sign.operand.col_offset > sign.col_offset + 1
            if not gap:
                continue
            part = ast.get_source_segment(text, node) or text
            base = ast.get_source_segment(text, node.left) or "x"
            operand = _operand_text(text, sign.operand)
            raise ExpressionError(
                f"{field}: expected an exponent after ** (col {sign.col_offset + 1}), got {_shorten(part)!r}, which "
                f"reads as {base}**({s}{operand}); write {base}**({s}{operand}) if that is meant, else the missing exponent"
            )
        meant = _SIGNS.get((type(node.op), type(sign.op)))
        line, col = _column_after(text, node.left)
        if meant is None or (line, col) != (sign.lineno, sign.col_offset):  # the sign right after the operator
            continue
        pair = text.splitlines()[line - 1][col - 1 : col + 1]
        operand = _shorten(_operand_text(text, sign.operand), 24)
        raise ExpressionError(
            f"{field}: expected one operator at col {col}, got {pair!r}, which reads as {meant!r}; write {meant} "
            f"if that is meant, or {pair[0]} ({s}{operand})"
        )


def _number(value: int | float, field: str) -> sp.Expr:
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ExpressionError(f"{field}: expected a finite number, got {value!r}")
        # repr gives the shortest string that round-trips, so 1.5 -> 3/2 and 0.3 -> 3/10:
        # literals stay exact and symbolic identities can be proved, not just sampled.
        return sp.Rational(repr(value))
    if abs(value) >= 10**MAX_CONSTANT_DIGITS:
        raise ExpressionError(
            f"{field}: expected a number below 1e{MAX_CONSTANT_DIGITS}, got an integer with {len(str(abs(value)))} digits"
        )
    return sp.Integer(value)


#: What a refused kind of syntax is called in a message, and what to write instead.
_SYNTAX = {
    ast.Tuple: ("a comma (a tuple)", ""),
    ast.Compare: ("a comparison", "; write the objective f alone: it means the region f <= 0"),
    ast.BoolOp: ("'and'/'or'", "; a region of several objectives is the intersection of their f <= 0"),
    ast.IfExp: ("'if ... else'", "; Min, Max or Abs write a piecewise expression"),
}


class _Builder:
    def __init__(self, names: Mapping[str, sp.Expr], field: str, text: str) -> None:
        self.names = names
        self.field = field
        self.text = text

    def fail(self, node: ast.AST, what: str, hint: str = "") -> ExpressionError:
        return ExpressionError(f"{self.field}: {what} is not allowed (col {_column(self.text, node)}){hint}")

    def build(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise ExpressionError(f"{self.field}: expected nesting depth at most {MAX_DEPTH}")
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise self.fail(node, f"the literal {node.value!r}")
            return _number(node.value, self.field)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            operand = self.build(node.operand, depth + 1)
            if isinstance(node.op, ast.USub):
                return -operand
            if isinstance(node.op, ast.UAdd):
                return operand
            raise self.fail(node, f"the operator {type(node.op).__name__}")
        if isinstance(node, ast.BinOp):
            left = self.build(node.left, depth + 1)
            right = self.build(node.right, depth + 1)
            if isinstance(node.op, ast.Pow):
                return self.power(node, left, right)
            op = _BINOPS.get(type(node.op))
            if isinstance(node.op, ast.BitXor):
                # not the node's operands: ^ binds more loosely than + in Python ("x1^2 + 1" is x1^(2 + 1))
                raise self.fail(
                    node, "the operator ^ (BitXor)", f"; write a power with **: {_shorten(self.text.replace('^', '**'))!r}"
                )
            if op is None:
                raise self.fail(node, f"the operator {type(node.op).__name__}")
            if isinstance(node.op, ast.Div) and right == 0:
                raise ExpressionError(f"{self.field}: division by zero")
            return op(left, right)
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        what, hint = _SYNTAX.get(type(node), (f"{type(node).__name__} syntax", ""))
        raise self.fail(node, what, hint)

    def name(self, node: ast.Name) -> sp.Expr:
        ident = node.id
        if ident in self.names:
            return self.names[ident]
        if ident in CONSTANTS:
            return CONSTANTS[ident]
        if ident in FUNCTIONS:
            raise ExpressionError(f"{self.field}: function {ident!r} must be called, got it as a name")
        known = sorted(set(self.names) | set(CONSTANTS))
        coords = sorted((k for k in self.names if re.fullmatch(r"x[1-9]\d*", k)), key=lambda k: int(k[1:]))
        if coords and re.fullmatch(r"x[1-9]\d*", ident):
            raise ExpressionError(
                f"{self.field}: unknown name {ident!r}: the design is {len(coords)}-dimensional "
                f"(coordinates {', '.join(coords)} only)"
            )
        raise ExpressionError(
            f"{self.field}: unknown name {ident!r}; expected one of {', '.join(known)} (declare it under [constants])"
        )

    def power(self, node: ast.AST, base: sp.Expr, exponent: sp.Expr) -> sp.Expr:
        if exponent.is_number:
            value = complex(sp.N(exponent, 15))
            if abs(value) > MAX_EXPONENT:
                raise ExpressionError(f"{self.field}: expected an exponent of magnitude at most {MAX_EXPONENT}, got {exponent}")
            if base.is_number:
                magnitude = abs(complex(sp.N(base, 15)))
                digits = abs(value.real) * math.log10(magnitude) if magnitude > 0 else 0.0
                if abs(digits) > MAX_CONSTANT_DIGITS:
                    raise ExpressionError(f"{self.field}: constant power {base}**{exponent} exceeds 1e{MAX_CONSTANT_DIGITS}")
                if magnitude == 0 and value.real < 0:
                    raise ExpressionError(f"{self.field}: division by zero in {base}**{exponent}")
        return sp.Pow(base, exponent)

    def call(self, node: ast.Call, depth: int) -> sp.Expr:
        if not isinstance(node.func, ast.Name):
            raise self.fail(node, "a call of anything but a listed function")
        fname = node.func.id
        if fname not in FUNCTIONS:
            raise ExpressionError(f"{self.field}: unknown function {fname!r}; expected one of {', '.join(sorted(FUNCTIONS))}")
        sharpness = None
        if node.keywords and fname in SOFT:
            extra = [k.arg for k in node.keywords if k.arg != "sharpness"]
            if extra or len(node.keywords) > 1:
                raise self.fail(
                    node, f"the keyword argument {(extra or ['sharpness'])[0]!r}", f"; {fname} takes sharpness=c only"
                )
            sharpness = self.build(node.keywords[0].value, depth + 1)
        elif node.keywords:
            raise self.fail(node, "a keyword argument")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.fail(node, "a starred argument")
        lo, hi = ARITY[fname]
        if len(node.args) < lo or (hi is not None and len(node.args) > hi):
            want = f"{lo}" if lo == hi else f"at least {lo}"
            raise ExpressionError(f"{self.field}: {fname} takes {want} argument(s), got {len(node.args)}")
        args = [self.build(a, depth + 1) for a in node.args]
        if fname in SOFT:
            where = f"{self.field}: {fname}"
            return FUNCTIONS[fname](*args, sharpness=DEFAULT_SHARPNESS if sharpness is None else sharpness, field=where)  # type: ignore[operator]
        return FUNCTIONS[fname](*args)  # type: ignore[operator]


def body_symbols(dimension: int) -> tuple[sp.Symbol, ...]:
    """Body-frame coordinates ``x1..xn`` in which objectives f_l are written (2)."""
    return tuple(sp.Symbol(f"x{k + 1}", real=True) for k in range(dimension))


TIME = sp.Symbol("t", real=True)
