"""Pages generated from the code's own tables at build time, so that they cannot drift.

A page marks a generated part with an HTML comment on a line of its own:

``<!-- generated: scenario-keys -->``
    The scenario format: one row per key of ``swarmshape.scenario.TOP_KEYS`` and
    ``TABLE_KEYS`` (and ``[region] shape``, ``[region] potential``), described in
    ``docs/_data/scenario-keys.md``.  A key the code reads without a description, or a
    description of a key the code does not read, stops the build.
``<!-- generated: shapes -->``
    The built-in shapes with their parameters and defaults, from ``symbolic.SHAPES``.
``<!-- generated: models -->``
    The built-in robot models with their true parameters, from ``symbolic.MODELS``.
``<!-- generated: checks -->``
    One section per check of ``verify.checks.REGISTRY``, in the order ``verify`` runs
    them, described in ``docs/_data/checks.md`` (the same rule as the keys).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

DATA = Path(__file__).resolve().parents[1] / "_data"
_ROW_KEY = re.compile(r"^\| `([^`]+)` \|")


def code_keys() -> list[str]:
    """Every scenario key the reader accepts, as the format page names it (``name``, ``[robots] seed``, ...)."""
    from swarmshape.scenario import TABLE_KEYS, TOP_KEYS

    keys = []
    for top in sorted(TOP_KEYS):
        if top in TABLE_KEYS:
            table = f"[[{top}]]" if top == "objective" else f"[{top}]"  # an array of tables
            keys.extend(f"{table} {sub}" for sub in sorted(TABLE_KEYS[top]))
        elif top == "region":  # the shape's own parameters sit beside these two
            keys.extend(["[region] shape", "[region] potential"])
        elif top == "constants":
            keys.append("[constants]")
        else:
            keys.append(top)
    return keys


def _described(name: str) -> tuple[list[str], dict[str, str]]:
    """The header and the rows of a data file's table, by the key in each row's first cell."""
    lines = (DATA / name).read_text(encoding="utf-8").splitlines()
    table = [ln for ln in lines if ln.startswith("|")]
    rows: dict[str, str] = {}
    for line in table[2:]:
        found = _ROW_KEY.match(line)
        if not found:
            raise ValueError(f"docs/_data/{name}: expected a row opening with a `key` cell, got {line[:60]!r}")
        rows[found.group(1)] = line
    return table[:2], rows


def scenario_keys_table() -> str:
    """The scenario format's table: the code's keys, each with its type, default and meaning."""
    header, rows = _described("scenario-keys.md")
    keys = code_keys()
    missing = [k for k in keys if k not in rows]
    extra = [k for k in rows if k not in keys]
    if missing or extra:
        raise ValueError(
            "docs/_data/scenario-keys.md: expected a row for every key of swarmshape.scenario's key table, "
            f"got none for {missing} and rows for keys it does not read: {extra}"
        )
    order = list(rows)  # the data file's reading order; every key is there, checked above
    return "\n".join([*header, *(rows[k] for k in order)])


def shapes_table() -> str:
    import swarmshape.symbolic as S

    out = ["| shape | dimension | parameters (defaults) | what it is |", "|---|---|---|---|"]
    for shape in S.SHAPES.values():
        params = ", ".join(f"`{k} = {v}`" for k, v in shape.parameters.items())
        doc = " ".join(shape.doc.split()).replace("``", "`").replace("|", "\\|")
        out.append(f"| `{shape.name}` | {shape.dimension} | {params} | {doc} |")
    return "\n".join(out)


def models_table() -> str:
    import swarmshape.symbolic as S

    out = ["| model | parameters (true values) |", "|---|---|"]
    for name, build in S.MODELS.items():
        m = build(2)
        params = ", ".join(f"`{p} = {v:g}`" for p, v in zip(m.parameters, m.true_values, strict=True))
        out.append(f"| `{name}` | {params} |")
    return "\n".join(out)


def checks_sections() -> str:
    """One section per registered check, in the registry's order."""
    from swarmshape.verify.checks import REGISTRY

    text = (DATA / "checks.md").read_text(encoding="utf-8")
    described = dict(re.findall(r"^- `(\w+)`: (.*)$", text, flags=re.M))
    names = [name for name, _ in REGISTRY]
    missing = [n for n in names if n not in described]
    extra = [n for n in described if n not in names]
    if missing or extra:
        raise ValueError(
            "docs/_data/checks.md: expected one entry for every check of verify.checks.REGISTRY, "
            f"got none for {missing} and entries for checks it does not hold: {extra}"
        )
    return "\n\n".join(f"### `{name}`\n\n{described[name]}" for name in names)


GENERATORS = {
    "scenario-keys": scenario_keys_table,
    "shapes": shapes_table,
    "models": models_table,
    "checks": checks_sections,
}


def expand(text: str) -> str:
    """``text`` with every ``<!-- generated: NAME -->`` line replaced by its generated Markdown."""

    def one(found: re.Match[str]) -> str:
        name = found.group(1)
        if name not in GENERATORS:
            raise ValueError(f"expected a generated part among {sorted(GENERATORS)}, got {name!r}")
        return GENERATORS[name]()

    return re.sub(r"^<!-- generated: ([\w-]+) -->$", one, text, flags=re.M)


def _source_read(app: Any, docname: str, source: list[str]) -> None:
    from sphinx.errors import ExtensionError

    try:
        source[0] = expand(source[0])
    except ValueError as exc:
        raise ExtensionError(f"{docname}: {exc}") from exc


#: Modules outside swarmshape whose names docstrings cite (no intersphinx: the build is offline).
EXTERNAL = ("enum.", "scipy.", "numpy.", "np.", "sympy.", "sp.", "casadi.", "ca.", "dask.", "distributed.", "pathlib.", "typing.")


def _escape_bars(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """|x| in a docstring's prose is a norm, not a reST substitution: escape it outside tables."""
    for i, line in enumerate(lines):
        if "|" in line and not line.lstrip().startswith(("| ", "+-", "+=")):  # reST line blocks and grid tables
            lines[i] = re.sub(r"(?<!\\)\|", r"\\|", line)


def _resolve_short(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    """A docstring's short name (``sim.simulate``, ``derive``) resolved among swarmshape's objects."""
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    if target.startswith(EXTERNAL) or target.split(".")[-1].startswith("_"):
        return contnode  # an external or private name: shown as code, not linked
    domain = env.get_domain("py")
    names = [n for n in domain.objects if n == f"swarmshape.{target}" or n.endswith(f".{target}")]
    if len(names) >= 1:
        from sphinx.util.nodes import make_refnode

        name = min(names, key=len)
        return make_refnode(
            app.builder, node["refdoc"], domain.objects[name].docname, domain.objects[name].node_id, contnode, name
        )
    return contnode  # a name the reference does not document (a module's helper): shown as code


def setup(app: Any) -> dict[str, Any]:
    app.connect("source-read", _source_read)
    app.connect("autodoc-process-docstring", _escape_bars, priority=100)
    app.connect("missing-reference", _resolve_short)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
