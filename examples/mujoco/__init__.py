"""A real physics engine in the loop: the exported C controller drives a swarm in MuJoCo.

Each robot is a sphere on slide joints with the scenario's true mass and damping and a force
motor per joint; the exported ``swarmshape_step`` runs for every robot every 1/rate (the
per-robot loop in C, ``swarm_step.c``), u is held between samples and θ̂ is each robot's
state.  ``python examples/mujoco/run.py SCENARIO`` from the clone's root runs it
(docs/guide/robot.md); :mod:`.harness` is the code.
"""
