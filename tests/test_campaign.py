"""Campaigns on Dask: the plan, a local cluster, an external scheduler, a killed worker, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from swarmshape import ScenarioError, sim
from swarmshape import campaign as cp
from swarmshape.cli import main
from swarmshape.scenario import load_scenario

BIN = Path(sys.executable).parent
# Short runs: 30 robots of paper-circle for 0.5 s take about 0.1 s each.
SMALL = ["--robots", "30", "--duration", "0.5"]


def test_vary_lists_ranges_and_seed():
    assert cp.parse_vary("controller.alpha=50,70,90").values == (("50", 50), ("70", 70), ("90", 90))
    # START:STOP:STEP includes STOP: 50, 100, 150, 200.
    assert [v for _, v in cp.parse_vary("robots.count=50:200:50").values] == [50, 100, 150, 200]
    # A float range: 0.1 + k 0.05 for k = 0..2 (0.2 within rounding of the count).
    assert [round(v, 12) for _, v in cp.parse_vary("controller.kp=0.1:0.2:0.05").values] == [0.1, 0.15, 0.2]
    assert cp.parse_vary("seed") == cp.Vary("seed", None)
    # given seeds are the scenario's robots.seed (seed=0,1 is not "unknown key 'seed'")
    assert cp.parse_vary("seed=0,1") == cp.parse_vary("robots.seed=0,1") == cp.Vary("robots.seed", (("0", 0), ("1", 1)))
    for bad, what in [
        ("alpha", "expected seed"),
        ("robots.count=1:5", "three numbers"),
        ("robots.count=5:1:1", "STOP >= START"),
        ("robots.count=1:5:0", "STEP > 0"),
        ("controller.alpha=1,,2", "comma-separated"),
        ("controller.alpha=1,1", "distinct"),
        ("__import__('os')=1", "dotted key"),
    ]:
        with pytest.raises(cp.CampaignError, match=what):
            cp.parse_vary(bad)


def test_plan_is_a_grid_with_common_seeds():
    runs = cp.plan(2, [cp.parse_vary("controller.alpha=50,70,90"), cp.parse_vary("seed")], base_seed=10)
    assert len(runs) == 6 and [r.index for r in runs] == list(range(6))
    # Repetition k of every grid point gets seed 10 + k (common random numbers).
    assert [(r.values["controller.alpha"], r.values["seed"]) for r in runs] == [(a, 10 + k) for a in (50, 70, 90) for k in (0, 1)]
    assert runs[3].overrides == ("controller.alpha=70", "robots.seed=11")
    with pytest.raises(cp.CampaignError, match="identical runs"):
        cp.plan(3, [cp.parse_vary("controller.alpha=1,2")], 0)
    with pytest.raises(cp.CampaignError, match="once"):
        cp.plan(1, [cp.parse_vary("seed"), cp.parse_vary("seed")], 0)
    with pytest.raises(cp.CampaignError, match=">= 1"):
        cp.plan(0, [], 0)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--runs", "4"], "add --vary seed"),
        (["--vary", "controller.alpha=50,-1"], "controller.alpha"),
        (["--vary", "controller.alhpa=1,2"], "alhpa"),
        (["--vary", "robots.count=0:0:1"], "robots.count"),
        (["--scheduler", "http://x"], "--scheduler"),
        (["--workers", "0"], "--workers"),
    ],
)
def test_bad_campaigns_are_refused_before_any_run(tmp_path, capsys, argv, message):
    out = tmp_path / "c"
    assert main(["campaign", "paper-circle", *SMALL, "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and "Traceback" not in err
    assert not (out / cp.JOURNAL).exists()


def test_seeds_of_a_start_from_a_file_are_refused_as_identical_runs(tmp_path, capsys):
    # --vary seed --runs 2 with robots.initial from a CSV would run two bit-identical runs
    # (the seed draws nothing but the placement, which the file gives).
    (tmp_path / "start.csv").write_text("x1,x2\n0.1,0\n-0.4,0.2\n0.5,0.5\n")
    out = tmp_path / "c"
    argv = ["campaign", "paper-circle", "--runs", "2", "--vary", "seed", "--out", str(out)]
    sets = ["--set", "simulation.duration=0.05", "--set", "robots.count=3", "--set", f"robots.initial='{tmp_path / 'start.csv'}'"]
    assert main([*argv, *sets]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--vary seed: expected a scenario whose robots the seed places" in err, err
    assert "its 2 runs would be identical" in err and not (out / cp.JOURNAL).exists()


@pytest.mark.slow
def test_local_cluster_of_two_workers(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["campaign", "paper-circle", "--runs", "3", "--vary", "seed", "--vary", "simulation.max_steps=50,100000"]
    assert main([*argv, *SMALL, "--workers", "2", "--out", str(out)]) == 0
    rows = cp.read_journal(out)
    assert sorted(r["run"] for r in rows) == list(range(6))
    # A run that cannot go on is a row with its status and reason, not a crashed campaign.
    starved = [r for r in rows if r["simulation.max_steps"] == 50]
    assert all(r["status"] == "failed" and "step budget" in r["reason"] for r in starved)
    assert all(r["status"] == "ok" for r in rows if r["simulation.max_steps"] == 100000)
    # Rows are the runs themselves: the seed-1 row equals a direct simulation with seed 1.
    direct = sim.simulate(load_scenario("paper-circle", ["robots.count=30", "simulation.duration=0.5", "robots.seed=1"]).setup())
    row = next(r for r in rows if r["seed"] == 1 and r["status"] == "ok")
    assert row["lyapunov_final"] == direct.metrics()["lyapunov_final"]
    assert len({r["worker"] for r in rows}) == 2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed_runs"] == 6 and summary["statuses"] == {"failed": 3, "ok": 3}
    assert [g["success_rate"] for g in summary["by_varied_key"]["simulation.max_steps"]] == [0.0, 1.0]
    import pyarrow.parquet as pq

    table = pq.read_table(out / "campaign.parquet")
    assert table.num_rows == 6 and {"seed", "simulation.max_steps", "status", "min_pair_distance"} <= set(table.column_names)
    assert (out / "summary.png").stat().st_size > 10_000
    # The same DIR is not overwritten by a new campaign.
    assert main([*argv, *SMALL, "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err


@pytest.mark.slow
def test_campaign_with_verify_has_a_verdict_per_check(tmp_path):
    from swarmshape import verify

    out = tmp_path / "c"
    argv = ["campaign", "paper-circle", "--runs", "2", "--vary", "seed", *SMALL, "--verify", "--states", "20", "--workers", "1"]
    assert main([*argv, "--out", str(out)]) == 0
    rows = cp.read_journal(out)
    assert len(rows) == 2
    names = [n for n, _ in verify.REGISTRY]
    for row in rows:
        assert {k[6:] for k in row if k.startswith("check.")} == set(names)
        assert row["check.vdot_identity"] == row["check.vdot_nonpositive_trajectory"] == "passed"
        assert row["check.moving_region_identity"] == "not applicable"
    # Design-only checks ran once on the worker; the second run reuses their verdicts.
    assert all(rows[0][f"check.{n}"] == rows[1][f"check.{n}"] for n in verify.checks.DESIGN_ONLY)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["checks_failed"]) == set(names) and summary["success_rate"] == 1.0


def test_csv_table_when_pyarrow_is_absent(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_pyarrow(name, *args, **kwargs):
        if name.startswith("pyarrow"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pyarrow)
    rows = [{"run": 1, "repetition": 0, "status": "ok", "x": 2.5}, {"run": 0, "repetition": 0, "status": "diverged", "x": None}]
    path = cp.write_table(rows, tmp_path)
    assert path.name == "campaign.csv"
    assert path.read_text().splitlines() == ["run,repetition,status,x", "0,0,diverged,", "1,0,ok,2.5"]


def _dask(*args: str, log: Path) -> subprocess.Popen:
    env = {**os.environ, "DASK_LOGGING__DISTRIBUTED": "warning"}
    with open(log, "w") as fh:  # the child keeps its own copy of the descriptor
        return subprocess.Popen([str(BIN / "dask"), *args], stdout=subprocess.DEVNULL, stderr=fh, env=env)


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def dask_cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1 (no nanny, so a
    killed worker stays dead); yields (address, worker processes), stops them after."""
    sched_file = tmp_path / "scheduler.json"
    procs = [
        _dask(
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(sched_file),
            log=tmp_path / "s.log",
        )
    ]
    try:
        _wait_for(sched_file.exists, 60, "the scheduler")
        _wait_for(lambda: "address" in sched_file.read_text(), 10, "the scheduler file")
        address = json.loads(sched_file.read_text())["address"]
        workers = [
            _dask(
                "worker",
                address,
                "--nthreads",
                "1",
                "--no-nanny",
                "--no-dashboard",
                "--host",
                "127.0.0.1",
                log=tmp_path / f"w{k}.log",
            )
            for k in range(2)
        ]
        procs += workers
        from dask.distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in reversed(procs):  # workers first, then the scheduler
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.slow
def test_campaign_on_an_external_scheduler(tmp_path, dask_cluster):
    address, _ = dask_cluster
    out = tmp_path / "c"
    assert (
        main(["campaign", "paper-circle", "--runs", "4", "--vary", "seed", *SMALL, "--scheduler", address, "--out", str(out)])
        == 0
    )
    rows = cp.read_journal(out)
    assert sorted(r["run"] for r in rows) == [0, 1, 2, 3] and all(r["status"] == "ok" for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scheduler"] == address and summary["workers"] == 2


def _campaign_process(out: Path, *argv: str, sigint_ignored: bool = False) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "swarmshape", "campaign", "paper-circle", "--vary", "seed", "--out", str(out), *argv]
    if sigint_ignored:  # an ignored signal stays ignored across exec
        cmd = ["sh", "-c", 'trap "" INT; exec "$@"', "sh", *cmd]
    # a process group of its own, as a terminal's job: a Ctrl-C there reaches every process of it
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)


@pytest.mark.slow
def test_a_killed_worker_loses_no_run(tmp_path, dask_cluster):
    address, workers = dask_cluster
    out = tmp_path / "c"
    # 8 runs of about 0.5 s on 2 workers: until the last two, both always hold a run, so
    # the worker killed after the first row dies in the middle of one.
    proc = _campaign_process(out, "--runs", "8", "--robots", "60", "--duration", "3", "--scheduler", address)
    try:
        _wait_for(lambda: len(cp.read_journal(out)) >= 1, 180, "the first row")
        workers[0].kill()
        at_kill = len(cp.read_journal(out))
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert at_kill <= 6  # at least two runs were left, so the killed worker held one
    rows = cp.read_journal(out)
    assert sorted(r["run"] for r in rows) == list(range(8)) and all(r["status"] == "ok" for r in rows)
    # Runs the dead worker had finished keep its name; the rest came from the survivor.
    assert {r["worker"].split(":")[1] for r in rows} <= {str(workers[0].pid), str(workers[1].pid)}
    assert "8 of 8 runs done, 8 ok" in stdout


@pytest.mark.slow
def test_interrupted_campaign_resumes_where_it_stopped(tmp_path):
    out = tmp_path / "c"
    argv = (
        "--runs",
        "10",
        "--robots",
        "60",
        "--duration",
        "3",
        "--workers",
        "1",
    )  # 10: on a loaded machine 6 had all ended before the SIGINT came
    # Started with SIGINT ignored, as a shell without job control starts `cmd &` (as CI
    # may): the campaign still stops on kill -INT, as simulate does.  The SIGINT goes
    # to the whole process group, as a terminal's Ctrl-C: the Dask workers
    # start with SIGINT ignored and the campaign closes them, so none prints a
    # KeyboardInterrupt traceback.
    proc = _campaign_process(out, *argv, sigint_ignored=True)
    try:
        _wait_for(lambda: len(cp.read_journal(out)) >= 2, 180, "two rows")
        os.killpg(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert "--resume" in stderr and "Traceback" not in stderr and len(stderr.splitlines()) == 1, stderr
    before = (out / cp.JOURNAL).read_text().splitlines()
    assert 2 <= len(before) < 10
    assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    # A crash mid-write leaves a torn line: it is ignored and that run is redone.
    with open(out / cp.JOURNAL, "a") as fh:
        fh.write('{"run": 9, "status": "o')
    proc = _campaign_process(out, *argv, "--resume")
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert f"10 runs ({len(before)} already done)" in stdout
    rows = cp.read_journal(out)
    assert sorted(r["run"] for r in rows) == list(range(10))
    assert (out / cp.JOURNAL).read_text().splitlines()[: len(before)] == before  # finished runs kept, not redone


@pytest.mark.parametrize(
    ("sets", "judged"),
    [
        # 8 s saved every 0.05 s: verify judges its own first 5 s, saved every 2 ms.
        (["simulation.duration=8"], False),
        # 0.4 s saved every 2 ms already is verify's trajectory: simulated once, with ∫V̇.
        (["simulation.duration=0.4", "simulation.output_step=0.002"], True),
    ],
)
def test_campaign_verify_judges_the_trajectory_of_verify(sets, judged, monkeypatch):
    from swarmshape import verify

    seen = []

    def run_checks(ctx, only=None, progress=None):
        seen.append(ctx)
        return [verify.Check(name, "passed", None, None, "") for name in only]

    monkeypatch.setattr(verify, "run_checks", run_checks)
    monkeypatch.setattr(cp, "_DESIGN_MEMO", {})
    source = cp.Source.load("paper-circle", ["robots.count=30", *sets])
    row = cp.run_one(source, cp.Run(0, 0, {}, ()), check=True, states=5)
    assert row["status"] == "ok" and row["check.vdot_identity"] == "passed", row.get("reason")
    setup = source.scenario().setup()
    setup = replace(setup, settings=replace(setup.settings, threads=1))  # a campaign's run: one thread (below)
    # The same trajectory settings as `swarmshape verify` builds (Context.from_setup).
    want = verify.Context.from_setup(setup).setup.settings
    assert {ctx.setup.settings for ctx in seen} == {want} and want.output_step == 0.002
    assert want.duration == min(setup.settings.duration, 5.0)
    ctx = seen[-1]
    assert row["duration"] == setup.settings.duration  # the row is the scenario's own run
    if judged:
        assert ctx.run is not None and ctx.run.vdot_integral is not None and len(ctx.run.times) == 201
    else:
        assert ctx.run is None  # simulated by the context when a trajectory check asks


@pytest.mark.parametrize(("sets", "threads"), [([], 1), (["simulation.threads=2"], 2)])
def test_a_campaign_run_takes_one_thread_unless_the_scenario_says(sets, threads, monkeypatch):
    # The workers share the cores (one process per core): a run's right-hand side on every
    # core would oversubscribe them, so simulation.threads is 1 where the scenario is silent.
    seen = []
    real = sim.simulate

    def simulate(setup, **kw):
        seen.append(setup.settings.threads)
        return real(setup, **kw)

    monkeypatch.setattr(sim, "simulate", simulate)
    source = cp.Source.load("paper-circle", ["robots.count=5", "simulation.duration=0.05", *sets])
    row = cp.run_one(source, cp.Run(0, 0, {}, ()))
    assert row["status"] == "ok" and seen == [threads]


@pytest.mark.parametrize(
    ("sets", "vary", "ending"),
    [
        (["controller.alpha=-1"], (), "(set on the command line: controller.alpha=-1)"),
        (["controller.r=0.7"], (), "(with the command line's controller.r=0.7; the scenario alone is accepted)"),
        ([], ("controller.kp=0",), "(set on the command line: controller.kp=0)"),
    ],
)
def test_a_campaigns_refusals_say_what_the_command_line_set(sets, vary, ending):
    # as simulate, verify and codegen say it.
    source = cp.Source.load("paper-circle", sets)
    with pytest.raises(ScenarioError) as info:
        source.scenario(vary)
    assert str(info.value).startswith("paper-circle: ") and str(info.value).endswith(ending), str(info.value)


@pytest.mark.parametrize(("vary", "said"), [("seed=0,x", "got 'x'"), ("robots.seed=0,-1", "got -1"), ("seed=0,1.5", "got 1.5")])
def test_given_seeds_are_validated_before_any_run(vary, said):
    # Seeds are part of the grid's validation: --vary seed=0,x is refused up front, as any
    # other bad value is, and records no failed row.
    with pytest.raises(cp.CampaignError, match=rf"--vary: paper-circle: robots.seed: expected an integer.*{said}"):
        cp.load_campaign("paper-circle", [], 1, [vary], False, 10)
