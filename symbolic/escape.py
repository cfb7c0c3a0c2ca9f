"""Names as data: the label rule and one escaping function per output language.

A scenario's ``name``, an objective's ``label`` and a model's ``name`` are short labels
(:data:`LABEL_RULE`, checked by :func:`label_problem`): they name output folders and appear
in reports.  Any string that reaches an output still goes through the escaper of that
output's language, so a label from Python (an :class:`~swarmshape.symbolic.Objective` built
by hand, a model's parameter names) cannot change what the output means:

* generated C: :func:`c_comment` (text inside ``/* ... */`` or after ``//``) and
  :func:`c_string` (a whole string literal, quotes included);
* LaTeX: :func:`latex_text` (a ``\\text{}`` group for math mode);
* Markdown: :func:`markdown_text` (running text, table cells and headings);
* HTML: :func:`html.escape`, as everywhere in the package.
"""

from __future__ import annotations

import re

#: The label rule, as the errors state it.
LABEL_RULE = (
    "1 to 64 ASCII letters, digits, '-', '_', '.' and spaces, not starting with '-' or '.', not starting or ending with a space"
)
_LABEL = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_. -]{0,63}")
_LABEL_CHAR = re.compile(r"[A-Za-z0-9_. -]")


def label_problem(value: object) -> str | None:
    """None when ``value`` is a label (:data:`LABEL_RULE`), else what it is instead (for an error).

    ``"paper circle-2.b"`` is a label; ``"../x"``, ``"."``, ``"-v"`` and ``"a\\nb"`` are not.
    """
    if not isinstance(value, str):
        return f"a string, got <{type(value).__name__}>"
    if _LABEL.fullmatch(value) and not value.endswith(" "):
        return None
    return f"a short label ({LABEL_RULE}), got {shown(value)}"


def shown(value: str, limit: int = 40) -> str:
    """``repr(value)``, truncated to ``limit`` characters and saying how long it was."""
    if len(value) <= limit:
        return repr(value)
    return f"{value[:limit]!r}... ({len(value)} characters)"


def as_label(text: str, fallback: str = "scenario") -> str:
    """``text`` made a label: each character the rule does not allow becomes ``_``, leading
    ``-``, ``.`` and spaces and trailing spaces are dropped, at most 64 characters kept;
    ``fallback`` when nothing is left.  For names derived from a file's stem or a region's name."""
    text = "".join(ch if _LABEL_CHAR.fullmatch(ch) else "_" for ch in text)
    text = text.lstrip("-. ")[:64].rstrip(" ")
    return text if label_problem(text) is None else fallback


def _codepoint(ch: str) -> str:
    return f"<U+{ord(ch):04X}>"


def c_comment(text: str) -> str:
    """``text`` safe inside a C comment (``/* ... */`` or ``// ...``), on one line.

    Printable ASCII is kept except the backslash; any other character (newline, control
    and format characters such as bidirectional overrides, the backslash that would splice
    lines, non-ASCII) is written ``<U+XXXX>``.  A space separates ``*`` and ``/`` written
    side by side in either order (no ``*/`` ends the comment, no ``/*`` opens a nested one)
    and two ``?`` (no trigraph such as ``??/``, a backslash).
    """
    kept = "".join(ch if " " <= ch <= "~" and ch != "\\" else _codepoint(ch) for ch in str(text))
    return re.sub(r"(?<=\*)(?=/)|(?<=/)(?=\*)|(?<=\?)(?=\?)", " ", kept)


_C_ESCAPES = {'"': '\\"', "\\": "\\\\", "?": "\\?", "\n": "\\n", "\t": "\\t"}


def c_string(text: str) -> str:
    """``text`` as a C string literal, quotes included: ``"``, ``\\`` and ``?`` (trigraphs)
    escaped, other printable ASCII kept, every other byte of its UTF-8 as a three-digit octal
    escape (which, unlike ``\\x``, cannot swallow the characters after it)."""
    out = []
    for ch in str(text):
        if ch in _C_ESCAPES:
            out.append(_C_ESCAPES[ch])
        elif " " <= ch <= "~":
            out.append(ch)
        else:
            out.extend(f"\\{b:03o}" for b in ch.encode("utf-8", "surrogatepass"))
    return '"' + "".join(out) + '"'


#: LaTeX's special characters in math mode, where :func:`latex_text` writes them.
_LATEX_MATH = {
    "\\": r"\backslash{}",
    "{": r"\{",
    "}": r"\}",
    "$": r"\$",
    "&": r"\&",
    "#": r"\#",
    "%": r"\%",
    "_": r"\_",
    "^": r"\hat{}",
    "~": r"\sim{}",
}


def latex_text(text: str) -> str:
    """``text`` as LaTeX for math mode: runs of ordinary characters as ``\\text{...}``, each of
    ``\\ { } $ & # % _ ^ ~`` as its math-mode command between them (``\\_``, ``\\{``,
    ``\\backslash{}``...), control characters as spaces.

    The special characters are written outside ``\\text{}`` because renderers disagree about
    escapes inside it (MathJax shows ``\\text{a\\_b}`` as ``a\\_b``; LaTeX needs ``\\_``); in
    math mode LaTeX, MathJax, KaTeX and latex2mathml read them alike.  The result is one
    balanced group of braces that closes nothing around it.
    """
    parts: list[str] = []
    run: list[str] = []
    for ch in str(text):
        if ch in _LATEX_MATH:
            if run:
                parts.append(r"\text{" + "".join(run) + "}")
                run = []
            parts.append(_LATEX_MATH[ch])
        else:
            run.append(" " if ch < " " or "\x7f" <= ch <= "\x9f" or ch in "\u2028\u2029" else ch)
    if run or not parts:
        parts.append(r"\text{" + "".join(run) + "}")
    return "".join(parts)


def markdown_text(text: str) -> str:
    """``text`` as literal Markdown (CommonMark and GitHub's), on one line, also inside a table cell.

    Backslash-escaped: ``\\ ` * [ ] < > # | ~ $ & !`` everywhere, ``_`` where it could open or
    close emphasis (not inside a word such as ``theta_hat``), and a line's opening ``-``, ``+``,
    ``=`` or ``1.``/``1)`` (a list or a heading underline).  Line breaks become spaces.
    """
    text = re.sub(r"[\r\n\u2028\u2029]+", " ", str(text))
    text = re.sub(r"([\\`*\[\]<>#|~$&!])", r"\\\1", text)
    text = re.sub(r"(?<![A-Za-z0-9])_|_(?![A-Za-z0-9])", r"\\_", text)
    text = re.sub(r"^(\s*)([-+=])", r"\1\\\2", text)
    return re.sub(r"^(\s*\d+)([.)])", r"\1\\\2", text)
