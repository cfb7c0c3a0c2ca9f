"""``python examples/mujoco/run.py SCENARIO``: the exported controller drives the swarm in MuJoCo.

Run from the clone's root with any install of swarmshape (``python -m examples.mujoco.run``
works too, with an editable install).  Writes ``DIR/result.json`` (the run's settings, the positions at
the output times, the robots' Lyapunov shares summed there, the codes ``swarmshape_step``
returned, saturation and the θ̂ range) and
the build in ``DIR/controller``, and prints one summary line.  Exit status 1: the run
diverged or a robot got no u at a sample; a bad argument or scenario is one line on stderr
and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from swarmshape.symbolic.errors import SwarmshapeError
from swarmshape.symbolic.files import prepare_output_dir, write_set

from swarmshape.scenario import load_scenario

try:
    from .harness import HarnessError, MujocoRun, run
except ImportError:  # python examples/mujoco/run.py: this folder is on sys.path, the clone's root is not
    from harness import HarnessError, MujocoRun, run


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python examples/mujoco/run.py", description=__doc__.splitlines()[0])
    p.add_argument("scenario", help="a built-in scenario's name or a TOML file")
    p.add_argument("--duration", type=float, help="simulated time, s (default the scenario's)")
    p.add_argument("--rate", type=float, help="control rate, Hz (default [controller] rate, else the exported header's)")
    p.add_argument("--robots", type=int, help="number of robots (default the scenario's)")
    p.add_argument("--seed", type=int, help="the start's seed")
    p.add_argument("--initial", help="the start: inside, outside or a CSV file of positions")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    p.add_argument("--output-step", type=float, help="time between saved positions, s (default the scenario's)")
    p.add_argument("--out", metavar="DIR", help="output directory (default out/<scenario name>-mujoco)")
    return p


def result_table(sc_name: str, res: MujocoRun) -> dict:
    """``result.json``'s content."""
    return {
        "scenario": sc_name,
        "status": res.status,
        "reason": res.reason,
        "robots": int(res.X.shape[1]),
        "rate_hz": res.rate,
        "physics_step_s": res.physics_step,
        "samples": res.samples,
        "codes": {str(k): v for k, v in sorted(res.codes.items())},
        "saturated_robot_samples": res.saturated,
        "saturated_robots": res.saturated_robots,
        "max_force_applied": res.max_force_seen,
        "u_finite": res.u_finite,
        "most_neighbours": res.most_neighbours,
        "estimate_range": {
            name: [float(res.estimate_low[:, k].min()), float(res.estimate_high[:, k].max())]
            for k, name in enumerate(res.parameters)
        },
        "wall_s": res.wall_s,
        "times": res.times.tolist(),
        "lyapunov_shares": res.lyapunov.tolist(),
        "positions": res.X.tolist(),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status: 0, 1 when the run diverged or a robot was left
    without u at a sample (a negative code), 2 on a bad input."""
    args = parser().parse_args(argv)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the scenario's own notes; this command reports the run
            sc = load_scenario(args.scenario, args.set).with_overrides(
                robots=args.robots, duration=args.duration, seed=args.seed, initial=args.initial
            )
        out = prepare_output_dir(args.out or Path("out") / f"{sc.name}-mujoco", error=HarnessError)
        res = run(sc, out / "controller", rate=args.rate, output_step=args.output_step)
        write_set(out, {"result.json": json.dumps(result_table(sc.name, res), indent=1) + "\n"})
    except SwarmshapeError as exc:
        sys.stderr.write(f"mujoco: error: {exc}\n")
        return 2
    sys.stdout.write(f"{sc.name}: {res.summary()}; {out / 'result.json'}\n")
    return 0 if res.status == "ok" and min(res.codes, default=0) >= 0 else 1


if __name__ == "__main__":
    sys.exit(main())
