"""symbolic.store: derived results kept on disk only for exactly their inputs and code."""

from __future__ import annotations

import dataclasses
import pickle
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp
from swarmshape.codegen.functions import pair_antisymmetric
from swarmshape.symbolic import store
from swarmshape.symbolic.cachedir import CacheWarning

from swarmshape import symbolic


@pytest.fixture
def own_store(tmp_path, monkeypatch):
    """A store of this test's own (the session's shared one holds other tests' results)."""
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(tmp_path))
    monkeypatch.delenv("SWARMSHAPE_STORE", raising=False)
    return tmp_path / store.STORE_DIR


class Counter:
    def __init__(self, value):
        self.calls, self.value = 0, value

    def __call__(self):
        self.calls += 1
        return self.value


def test_canonical_texts_tell_apart_what_derivations_tell_apart():
    x, xp = sp.Symbol("x"), sp.Symbol("x", positive=True)
    assert store.canonical(x) != store.canonical(xp)  # sqrt(x**2) simplifies for one only
    assert store.canonical(sp.Float(0.1)) != store.canonical(sp.Float(0.1 + 2**-56))
    assert store.canonical(0.1) != store.canonical(0.1 + 2**-56)  # repr keeps every bit
    assert store.canonical(1) != store.canonical(1.0) != store.canonical(True)
    assert store.canonical((1, 2)) != store.canonical([1, 2])
    assert store.canonical({"a": 1, "b": 2}) == store.canonical({"b": 2, "a": 1})
    assert store.canonical(np.array([1.0, 2.0])) != store.canonical(np.array([1.0, 2.0, 0.0]))
    c1, c2 = symbolic.circle(radius=1.5), symbolic.circle(radius=1.6)
    assert store.canonical(c1) == store.canonical(symbolic.circle(radius=1.5))
    assert store.canonical(c1) != store.canonical(c2)
    # a field's change is seen even where the expression is the same
    moved = dataclasses.replace(c1, objectives=(dataclasses.replace(c1.objectives[0], k=2.0),))
    assert store.canonical(moved) != store.canonical(c1)


@pytest.mark.parametrize("value", [lambda: 0, object(), {1, 2}])
def test_an_input_without_a_canonical_text_is_refused(value):
    with pytest.raises(TypeError):
        store.canonical(value)


def test_a_result_is_computed_once_and_then_read(own_store):
    compute = Counter({"answer": 42})
    assert store.stored("demo", (1, "a"), compute) == {"answer": 42}
    assert store.stored("demo", (1, "a"), compute) == {"answer": 42}
    assert compute.calls == 1
    assert len(list(own_store.glob("demo-*.pickle"))) == 1
    other = Counter("other")
    assert store.stored("demo", (2, "a"), other) == "other"  # other inputs: computed
    assert store.stored("else", (1, "a"), other) == "other"  # another kind: computed
    assert other.calls == 2


def test_unstorable_inputs_and_results_are_computed_every_time(own_store):
    compute = Counter(1)
    for _ in range(2):
        assert store.stored("demo", (lambda: 0,), compute) == 1
    assert compute.calls == 2
    unpicklable = Counter(lambda: 0)
    for _ in range(2):
        store.stored("demo", (3,), unpicklable)
    assert unpicklable.calls == 2
    assert not list(own_store.glob("*.pickle"))


def test_a_damaged_or_foreign_file_is_computed_again_and_replaced(own_store):
    compute = Counter([1, 2, 3])
    store.stored("demo", "k", compute)
    (path,) = own_store.glob("demo-*.pickle")
    path.write_bytes(path.read_bytes()[:7])  # truncated
    assert store.stored("demo", "k", compute) == [1, 2, 3]
    assert compute.calls == 2
    # a file at the right name for other inputs (a hash collision, or an edit): not returned
    path.write_bytes(pickle.dumps(("str:'not k'", "wrong")))
    assert store.stored("demo", "k", compute) == [1, 2, 3]
    assert compute.calls == 3
    assert store.stored("demo", "k", compute) == [1, 2, 3]
    assert compute.calls == 3


def test_errors_are_not_stored(own_store):
    calls = []

    def failing():
        calls.append(1)
        raise ValueError("no")

    for _ in range(2):
        with pytest.raises(ValueError):
            store.stored("demo", "e", failing)
    assert len(calls) == 2


def test_the_store_can_be_turned_off_and_survives_an_unwritable_cache(own_store, monkeypatch, tmp_path):
    monkeypatch.setenv("SWARMSHAPE_STORE", "0")
    compute = Counter(5)
    store.stored("demo", "x", compute)
    store.stored("demo", "x", compute)
    assert compute.calls == 2 and not own_store.exists()
    monkeypatch.delenv("SWARMSHAPE_STORE")
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("SWARMSHAPE_CACHE", str(blocker))  # the store's folder cannot be made
    private = r"using the private temporary folder '.*swarmshape-cache-.*' for this run \(removed at exit\)$"
    with pytest.warns(CacheWarning, match=rf"^cache: cannot create '.*a-file' \(Not a directory\); {private}"):
        assert store.stored("demo", "x", compute) == 5


def test_the_stored_geometry_and_proof_are_the_computed_ones(own_store, monkeypatch):
    """A design invented here: a superellipse with an offset and its own weight."""
    x1, x2 = symbolic.body_symbols(2)
    f = (x1 / 2) ** 4 + (x2 / sp.Rational(6, 5)) ** 4 - 1
    region = symbolic.Region((symbolic.Objective(expr=f, dimension=2, k=1.3, offset=(0.5, -0.2)),))
    g1 = symbolic.geometry(region)
    symbolic.geometry.cache_clear()  # the next one comes from disk, not memory
    g2 = symbolic.geometry(region)
    assert g2 is not g1
    np.testing.assert_array_equal(g1.interior_point, g2.interior_point)
    assert (g1.bounding_radius, g1.area, g1.objective_growth) == (g2.bounding_radius, g2.area, g2.objective_growth)
    assert len(list(own_store.glob("geometry-*.pickle"))) == 1
    for potential, antisymmetric in (("paper", True), ("barrier", True)):
        pair = symbolic.derive(region, pair_potential=potential).pair
        assert pair_antisymmetric(pair) is antisymmetric
        assert pair_antisymmetric(pair) is antisymmetric  # read back
    assert len(list(own_store.glob("antisymmetric-*.pickle"))) == 2


def test_a_false_proof_is_stored_as_false(own_store):
    """Pair terms whose force is not odd under swapping i and j (Δρ_ji = −Δρ_ij fails)."""
    pair = symbolic.derive(symbolic.circle()).pair
    lopsided = dataclasses.replace(pair, force=pair.force + sp.Matrix(pair.xi))  # adds x_i, not odd
    assert pair_antisymmetric(lopsided) is False
    assert pair_antisymmetric(lopsided) is False
    assert pair_antisymmetric(pair) is True  # the unchanged terms: another key


def test_a_second_process_reads_what_the_first_stored(own_store, tmp_path):
    """Across processes (the warm path of a command): the geometry is not sampled again."""
    code = (
        "import sys, time\n"
        "from swarmshape import symbolic\n"
        "import swarmshape.symbolic.checks as checks\n"
        "calls = []\n"
        "real = checks.radial_growth\n"
        "checks.radial_growth = lambda *a, **k: (calls.append(1), real(*a, **k))[1]\n"
        "g = symbolic.geometry(symbolic.ring(inner=0.7, outer=1.9))\n"
        "print(len(calls), round(g.bounding_radius, 12))\n"
    )
    env = {"SWARMSHAPE_CACHE": str(tmp_path), "PATH": "/usr/bin:/bin"}
    runs = [
        subprocess.run([sys.executable, "-P", "-c", code], env=env, capture_output=True, text=True, check=True) for _ in range(2)
    ]
    (c1, r1), (c2, r2) = (run.stdout.split() for run in runs)
    assert (c1, c2) == ("1", "0")  # sampled in the first process only
    assert r1 == r2
