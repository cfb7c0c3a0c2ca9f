"""swarmshape's swarm simulator (issue 4); :mod:`sim.reference` holds a hand-written numpy baseline."""
