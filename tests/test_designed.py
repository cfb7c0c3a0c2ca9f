"""paper-circle-outside-designed (issue 14, item 5): the paper's failing start, fixed by design.

The start and the gains are Fig. 5's (paper-circle-outside); only the region potential
(bounded slope), the pair potential (barrier) and the projection of (21) differ.  At
T = 20 s it must reach what Fig. 5 shows: every robot inside or within 1 cm (for the
circle f = |z|² − R², 1 cm outside is f = 1.51² − 1.5² ≈ 0.030; the target is f ≤ 0.02),
no two robots closer than 0.25 m at the end and none ever closer than the certified
bound, velocity error ≤ 0.1 m/s, V non-increasing.
"""

from __future__ import annotations

import pytest

from swarmshape import load_scenario, sim


@pytest.mark.slow
def test_the_designed_outside_start_reaches_fig_5():
    sc = load_scenario("paper-circle-outside-designed")
    paper = load_scenario("paper-circle-outside")
    assert sc.gains == paper.gains and sc.count == paper.count and sc.estimate == paper.estimate
    res = sim.simulate(sc.setup())
    m = res.metrics()
    assert m["status"] == "ok"
    assert m["max_region_violation"] <= 0.02, m["max_region_violation"]
    assert m["min_pair_distance"] >= 0.25, m["min_pair_distance"]
    assert m["max_velocity_error"] <= 0.1, m["max_velocity_error"]
    assert m["lyapunov_max_increase"] <= 1e-9
    cert = {b["quantity"]: b for b in m["certified"]["bounds"]}
    assert m["certified"]["applies"] and not res.certified.broken
    assert 0 < cert["pair distance"]["bound"] <= m["min_pair_distance_over_time"]
    for name, (lo, hi) in {"M": (0.2, 5.0), "beta": (0.0, 2.0)}.items():
        k = [str(p) for p in sc.model.parameters].index(name)
        # projection: θ̂ leaves its box by no more than the integration step that crosses a bound
        assert lo - 1e-3 <= res.H[:, :, k].min() and res.H[:, :, k].max() <= hi + 1e-3, name
