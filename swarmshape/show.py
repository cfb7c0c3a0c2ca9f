"""``swarmshape shapes`` and ``swarmshape show``: the built-in shapes, models and scenarios,
and a scenario's design with every derived term, printed for a person to read."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import textwrap
from typing import TYPE_CHECKING

import sympy as sp

from swarmshape import symbolic
from swarmshape.symbolic.display import display_terms, readable
from swarmshape.symbolic.smooth import gap_lines

if TYPE_CHECKING:
    from .scenario import Scenario

from .scenario import BUILTIN_SCENARIOS, load_scenario


def shapes_command(_: argparse.Namespace) -> int:
    out = ["Built-in shapes (use as [region] shape = NAME, with these parameters):"]
    for shape in symbolic.SHAPES.values():
        params = ", ".join(f"{k} = {v}" for k, v in shape.parameters.items())
        out.append(f"  {shape.name:<13} {shape.dimension}D  {params}")
        text = shape.doc.replace("``", "")  # reST literals read as plain text on a terminal
        width = max(shutil.get_terminal_size().columns, 40)
        out.extend(textwrap.wrap(text, width, initial_indent=" " * 20, subsequent_indent=" " * 20, break_on_hyphens=False))
    out.append("")
    out.append("Built-in robot models (use as [robots] model = NAME, or 'custom' with a [model] table):")
    for name, build in symbolic.MODELS.items():
        m = build(2)
        params = ", ".join(f"{p} = {v:g}" for p, v in zip(m.parameters, m.true_values))
        out.append(f"  {name:<20} {params}")
    out.append("")
    out.append("Built-in scenarios (use wherever a SCENARIO is taken):")
    column = max(len(name) for name in BUILTIN_SCENARIOS) + 1
    for name in BUILTIN_SCENARIOS:
        out.append(f"  {name:<{column}} {load_scenario(name).description}")
    print("\n".join(out))
    return 0


def show_command(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario, args.set)
    ctrl = sc.controller
    latex = args.latex
    lines = [f"Scenario {sc.name} ({sc.source}): {sc.description}".rstrip(": "), ""]
    lines.append(f"Region (dimension {sc.dimension}), body coordinates z_l = A(t)(x_i - x_o(t)) - c_l:")
    for l, obj in enumerate(sc.region.objectives):
        shown = sp.sstr(readable(obj.expr), full_prec=False)
        lines.append(f"  f_{l + 1} [{obj.label}]: {shown} <= 0   k_{l + 1} = {obj.k:g}, offset c_{l + 1} = {list(obj.offset)}")
    lines.append("  " + symbolic.geometry(sc.region).summary())
    lines.extend(f"  {note}" for note in (*gap_lines([o.expr for o in sc.region.objectives]), *sc.region.notes))
    for l, (obj, P) in enumerate(zip(sc.region.objectives, ctrl.regional.objective_potentials)):
        lines.append(f"Region potential (4) of f_{l + 1}: {obj.potential_name}, P_{l + 1}(f) = {P} for f > 0 (0 for f <= 0)")
    pair = ctrl.pair
    lines.append(
        f"Pair potential (11): {pair.potential_name}, Q(d) = {pair.distance_potential} for d = |x_i - x_j| < r (0 beyond)"
        + ("; Q -> oo as d -> 0" if pair.unbounded_at_zero else "")
    )
    lines.append(
        f"Path x_o(t) = {list(sc.path.coordinates)}, velocity {list(sc.path.velocity)}, acceleration {list(sc.path.acceleration)}"
    )
    if sc.motion.is_static:
        lines.append("Motion: none (A(t) = I)")
    else:
        ff = (
            "material velocity w(x_i, t) fed forward in xdot_r"
            if sc.motion.feedforward
            else "no feedforward (xdot_r = xdot_o - Delta)"
        )
        lines.append(f"Motion (33): angle(t) = {sc.motion.angle}, scale(t) = {sc.motion.scale}; {ff}")
    m = sc.model
    lines.append(
        f"Robot model {m.name}: theta = {list(m.parameters)}, true values {list(m.true_values)}, estimate(0) = {list(sc.estimate)}"
    )
    for key in ("M", "C", "D", "g"):
        lines.append(f"  {key} = {getattr(m, key).tolist()}")
    for prop in m.properties():
        lines.append(f"  {prop.name}: {prop.status} ({prop.detail})")
    values = ctrl.values(sc.gains)
    lines.append(
        "Gains: "
        + ", ".join(f"{k} = {v:g}" for k, v in values.items())
        + f", alpha_i = {sc.gains.alpha[0]:g}"
        + (" (per robot)" if len(sc.gains.alpha) > 1 else "")
        + f", r_N = {sc.gains.rN:g}"
    )
    lines.append(loop_line(sc))
    lines.append(
        f"Robots: {sc.count}, initial {sc.initial if isinstance(sc.initial, str) else 'from CSV'}, "
        f"initial velocity {sc.initial_velocity}, seed {sc.seed}; duration {sc.duration:g} s"
    )
    # COLUMNS, else the terminal's width; into a pipe or a file without COLUMNS, lines stay whole
    width = shutil.get_terminal_size().columns if "COLUMNS" in os.environ or sys.stdout.isatty() else None
    if not args.summary:
        lines.append("")
        lines.append("Derived terms for robot i" + (" (LaTeX)" if latex else "") + ":")
        for name, text in display_terms(ctrl, latex=latex, width=None if latex or width is None else width - 8):
            if latex:
                lines.append(f"% {name}\n{text}\n")
            else:
                body = text.splitlines()
                lines.append(f"{name}:")
                lines.extend("    " + b for b in body)
    text = "\n".join(lines if latex or width is None else [w for ln in lines for w in _wrap(ln, width)])
    try:
        print(text.replace("Heaviside(", "H("))
        sys.stdout.flush()
    except BrokenPipeError:  # show | head: the reader left; not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def loop_line(sc: Scenario) -> str:
    """The robot's loop: rate, force limit, neighbour slots and data age, and which control a run uses."""
    lp, g = sc.loop, sc.gains
    rate = f"rate {lp.rate:g} Hz" if lp.rate is not None else "no rate (continuous control)"
    if lp.max_force is None:
        force = "no force limit"
    elif len(lp.max_force) == 1:
        force = f"max_force |u| <= {lp.max_force[0]:g} N"
    else:
        force = "max_force |u_k| <= [" + ", ".join(f"{v:g}" for v in lp.max_force) + "] N"
    K = lp.slots(g.r, g.rN, sc.dimension)
    slots = f"{K} neighbour slots" + ("" if lp.neighbours is not None else " (the packing's count within r_N)")
    delay = f", neighbour data {lp.neighbour_delay:g} s old" if lp.neighbour_delay else ""
    mode = sc.settings.control if sc.settings.control != "auto" else "sampled" if lp.rate is not None else "continuous"
    return f"Robot loop: {rate}, {force}, {slots}{delay}; simulation.control = {mode}"


def _wrap(line: str, width: int) -> list[str]:
    """``line`` wrapped to ``width`` columns, continuation lines indented like it; pretty-printed
    terms (already wrapped by SymPy, spacing significant) are kept as they are."""
    if len(line) <= width or line.startswith("    "):
        return [line]
    indent = " " * (len(line) - len(line.lstrip()) + 4)
    return textwrap.wrap(line, width, subsequent_indent=indent, break_on_hyphens=False) or [line]
