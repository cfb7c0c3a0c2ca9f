"""Outputs replaced as a set (symbolic.files.write_set): a failure, a full disk, a file size
limit or a kill at any file of a run's or a report's set leaves the previous set byte for
byte and no staging folder; a user's files in the folder are kept."""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import signal
import subprocess
import traceback
from pathlib import Path

import pytest
from swarmshape.sim import output
from swarmshape.symbolic import files
from swarmshape.symbolic.files import write_set
from swarmshape.symbolic.interrupts import Interrupted, exit_status
from swarmshape.verify import report
from swarmshape.verify.checks import Check

from swarmshape import campaign, load_scenario, sim, verify

SIM_FILES = ["trajectory.npz", "snapshots.png", "lyapunov.png", "animation.gif", "result.json"]
REPORT_FILES = ["symbolic_remainder_N2_a.txt", "report.json", "report.md", "report.html"]


def _run(seed: int) -> sim.Result:
    sc = load_scenario(
        "paper-circle", ["robots.count=5", "simulation.duration=0.2", "simulation.output_step=0.05", f"robots.seed={seed}"]
    )
    result = sim.simulate(sc.setup())
    result.scenario_table = dict(sc.raw)
    return result


@pytest.fixture(autouse=True)
def quick_figures(monkeypatch):
    """Figures and the report's page drawn cheaply: what is tested is how the set is written
    (forked children inherit the stand-ins); the figures have tests of their own."""
    from matplotlib.figure import Figure

    def figure(result, *args, **kwargs):
        fig = Figure(figsize=(1, 1))
        fig.subplots().plot(result.times, result.lyapunov)
        return fig

    monkeypatch.setattr(output, "snapshots_figure", figure)
    monkeypatch.setattr(output, "lyapunov_figure", figure)
    monkeypatch.setattr(output, "animation_gif", lambda result, path: path.write_bytes(b"GIF89a" + result.X.tobytes()))
    monkeypatch.setattr(report, "report_figures", lambda ctx, checks: [])
    monkeypatch.setattr(report, "html_page", lambda ctx, checks, figs: f"<p>{ctx.name}: {report.summary(checks)}</p>\n")


@pytest.fixture(scope="module")
def runs() -> tuple[sim.Result, sim.Result]:
    """Two small runs (5 robots, 0.2 s) of different seeds: the previous set and the new one."""
    return _run(1), _run(2)


def _report(result: sim.Result, robots: int) -> tuple[verify.Context, list[Check]]:
    ctx = verify.Context(
        name=f"paper-circle {robots}", controller=result.controller, gains=result.gains, count=robots,
        alpha=result.gains.alpha, run=result,
    )  # fmt: skip
    check = Check("symbolic_vdot_identity", "passed", 0.0, 0.0, f"{robots} robots", {"files": {REPORT_FILES[0]: f"{robots}\n"}})
    return ctx, [check]


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def _staging(folder: Path) -> list[str]:
    """What a set's writer leaves beside the folder (staging, old, lock) and inside it (temporaries)."""
    beside = [p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}.")]
    return beside + [p.name for p in folder.iterdir() if p.name.startswith(".")]


def _previous(folder: Path, result: sim.Result) -> dict[str, bytes]:
    output.write_outputs(result, folder, animate=True)
    (folder / "notes.txt").write_text("a user's file\n")
    return _contents(folder)


def _fail_at(k: int, monkeypatch, error: int = errno.ENOSPC) -> None:
    """The k-th file of the next set is half written, then its write fails with ``error``."""
    write = files.write_member
    calls = [0]

    def member(path, data, encoding):
        calls[0] += 1
        if calls[0] == k + 1:
            path.write_bytes(b"half")
            raise OSError(error, os.strerror(error), str(path))
        write(path, data, encoding)

    monkeypatch.setattr(files, "write_member", member)


def _in_child(work) -> int:
    """``work()`` in a forked child (which shares the runs in memory); its wait status."""
    pid = os.fork()
    if pid == 0:
        code = 70
        try:
            code = work()
        except BaseException:  # noqa: BLE001 - the child reports by its exit status, never returns into pytest
            traceback.print_exc()
        finally:
            os._exit(code)
    return os.waitpid(pid, 0)[1]


def _signal_at(k: int, signum: int, times: int = 1) -> None:
    """In a child: ``signum`` sent to itself ``times`` times as the k-th file of the set starts."""
    write = files.write_member
    calls = [0]

    def member(path, data, encoding):
        calls[0] += 1
        if calls[0] == k + 1:
            for _ in range(times):
                os.kill(os.getpid(), signum)
        write(path, data, encoding)

    files.write_member = member


def _writes_run(result: sim.Result, folder: Path):
    def work() -> int:
        try:
            output.write_outputs(result, folder, animate=True)
        except Interrupted as exc:
            return exit_status(exc)
        except output.OutputError:
            return 2
        return 0

    return work


@pytest.mark.parametrize("k", range(len(SIM_FILES)))
def test_a_failure_at_any_file_of_a_run_leaves_the_previous_run(tmp_path, runs, monkeypatch, k):
    folder = tmp_path / "o"
    before = _previous(folder, runs[0])
    _fail_at(k, monkeypatch)
    with pytest.raises(output.OutputError, match=r"^--out: cannot write to '.*o': No space left on device$"):
        output.write_outputs(runs[1], folder, animate=True)
    assert _contents(folder) == before
    assert _staging(folder) == []


@pytest.mark.parametrize("k", range(len(REPORT_FILES)))
def test_a_failure_at_any_file_of_a_report_leaves_the_previous_report(tmp_path, runs, monkeypatch, k):
    folder = tmp_path / "v"
    verify.write_report(*_report(runs[0], 5), folder)
    before = _contents(folder)
    assert sorted(before) == sorted(REPORT_FILES)
    _fail_at(k, monkeypatch, errno.EFBIG)
    with pytest.raises(output.OutputError, match="File too large"):
        verify.write_report(*_report(runs[0], 7), folder)
    assert _contents(folder) == before
    assert _staging(folder) == []


@pytest.mark.slow
def test_a_file_size_limit_at_each_file_leaves_the_previous_run(tmp_path, runs):
    folder = tmp_path / "o"
    before = _previous(folder, runs[0])
    output.write_outputs(runs[1], tmp_path / "new", animate=True)
    sizes = {p.name: p.stat().st_size for p in (tmp_path / "new").iterdir()}  # the new set's files
    for limit in sorted({size - 1 for size in sizes.values()}):  # each limit stops the first file larger than it

        def limited(limit=limit) -> int:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
            return _writes_run(runs[1], folder)()

        assert _in_child(limited) == 2 << 8, limit  # exit 2: the write failed (EFBIG), said as --out's error
        assert _contents(folder) == before, limit
        assert _staging(folder) == []


@pytest.mark.slow
@pytest.mark.parametrize("k", range(len(SIM_FILES)))
def test_a_kill_at_any_file_of_a_run_leaves_one_whole_run(tmp_path, runs, k):
    folder = tmp_path / "o"
    before = _previous(folder, runs[0])
    new = tmp_path / "new"
    output.write_outputs(runs[1], new, animate=True)
    # SIGKILL: the previous run, byte for byte; what the writer left is removed by the next write
    status = _in_child(lambda: (_signal_at(k, signal.SIGKILL), _writes_run(runs[1], folder)())[1])
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
    assert _contents(folder) == before
    assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []
    assert _staging(folder) != []  # the killed writer's lock and staging folder, beside the folder
    # SIGTERM twice (the second goes through): the previous run; exit 143; the leftovers are gone
    assert _in_child(lambda: (_signal_at(k, signal.SIGTERM, 2), _writes_run(runs[1], folder)())[1]) == 143 << 8
    assert _contents(folder) == before
    assert _staging(folder) == []
    # SIGTERM once is held, as SIGINT: the new run is written whole, then the exit is 143
    assert _in_child(lambda: (_signal_at(k, signal.SIGTERM), _writes_run(runs[1], folder)())[1]) == 143 << 8
    got = _contents(folder)
    assert sorted(got) == sorted([*SIM_FILES, "notes.txt"]) and got["result.json"] == (new / "result.json").read_bytes()
    assert _staging(folder) == []


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_a_kill_at_any_file_of_a_report_leaves_the_previous_report(tmp_path, runs, signum):
    folder = tmp_path / "v"
    verify.write_report(*_report(runs[0], 5), folder)
    before = _contents(folder)
    for k in range(len(REPORT_FILES)):

        def work(k=k) -> int:
            _signal_at(k, signum)
            verify.write_report(*_report(runs[0], 7), folder)
            return 0

        status = _in_child(work)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signum, (k, status)  # ended as by the signal
        assert _contents(folder) == before, k
        files.clean_leftovers(folder)  # after SIGTERM nothing is left to clean; after SIGKILL this is the next write's
        assert _staging(folder) == [], k


def _tmpfs(path: Path, size: str) -> None:
    if os.geteuid() != 0 and os.environ.get("CI") != "true":
        pytest.skip("mounting a tmpfs needs root (run as root or with CI=true)")
    path.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], check=True)


def test_a_full_disk_leaves_the_previous_run_and_the_next_write_succeeds(tmp_path, runs):
    disk = tmp_path / "disk"
    _tmpfs(disk, "1m")
    try:
        folder = disk / "o"
        runs[0].save(folder)
        before = _contents(folder)
        st = os.statvfs(disk)
        (disk / "filler").write_bytes(b"\0" * max(0, st.f_bavail * st.f_frsize - sum(map(len, before.values())) // 2))
        with pytest.raises(output.OutputError, match=r"^--out: cannot write to '.*o': No space left on device$"):
            runs[1].save(folder)
        assert _contents(folder) == before
        assert _staging(folder) == []
        (disk / "filler").unlink()
        runs[1].save(folder)
        assert json.loads((folder / "result.json").read_text())["scenario_table"]["robots"]["seed"] == 2
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_a_users_files_are_carried_over_and_an_earlier_runs_animation_goes(tmp_path, runs):
    folder = tmp_path / "o"
    output.write_outputs(runs[0], folder, animate=True)
    (folder / "notes.txt").write_text("mine\n")
    (folder / "plots").mkdir()
    (folder / "plots" / "a.csv").write_text("1,2\n")
    (folder / "link").symlink_to("notes.txt")
    (folder / ".animation.gif.0123456789ab.tmp.gif").write_bytes(b"")  # a killed atomic_write's leftover
    inode = (folder / "notes.txt").stat().st_ino
    output.write_outputs(runs[1], folder)  # without --animate
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["trajectory.npz", "snapshots.png", "lyapunov.png", "result.json", "notes.txt", "plots", "link"]
    )
    assert (folder / "notes.txt").stat().st_ino == inode and (folder / "plots" / "a.csv").read_text() == "1,2\n"
    assert os.readlink(folder / "link") == "notes.txt"
    assert _staging(folder) == []


def test_a_fifo_in_the_folder_is_refused_and_the_previous_run_kept(tmp_path, runs):
    folder = tmp_path / "o"
    output.write_outputs(runs[0], folder)
    os.mkfifo(folder / "pipe")
    before = _contents(folder)
    with pytest.raises(output.OutputError, match=r"pipe' is not a file, a link or a folder, and cannot be carried"):
        output.write_outputs(runs[1], folder)
    assert _contents(folder) == before and (folder / "pipe").exists()
    assert _staging(folder) == []


def test_the_working_directory_is_refused_as_an_output_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(output.OutputError, match=r"^--out: '\.' is \(or holds\) the working directory"):
        output.prepare_directory(Path("."))
    with pytest.raises(OSError, match="is .or holds. the working directory"):
        write_set(tmp_path.parent, {"a.txt": "x"})


def test_without_an_atomic_exchange_the_renames_put_the_folder_back_on_failure(tmp_path, monkeypatch):
    monkeypatch.setattr(files, "_renameat2", lambda: None)
    folder = tmp_path / "o"
    write_set(folder, {"a.txt": "1", "b.txt": "2"})
    write_set(folder, {"a.txt": "3", "b.txt": "4"})
    assert _contents(folder) == {"a.txt": b"3", "b.txt": b"4"} and _staging(folder) == []
    rename = os.rename

    def second_fails(src, dst):
        if Path(src).name.startswith(".o.new-"):
            raise OSError(errno.EIO, "Input/output error")
        rename(src, dst)

    monkeypatch.setattr(os, "rename", second_fails)
    with pytest.raises(OSError, match="Input/output error"):
        write_set(folder, {"a.txt": "5", "b.txt": "6"})
    assert _contents(folder) == {"a.txt": b"3", "b.txt": b"4"} and _staging(folder) == []


def test_a_killed_writer_between_the_renames_is_undone_by_the_next_write(tmp_path):
    folder = tmp_path / "o"
    write_set(folder, {"a.txt": "old"})
    token = "0123456789ab"
    (tmp_path / f".o.{token}.lock").write_bytes(b"")  # nobody holds it: its writer died
    os.rename(folder, tmp_path / f".o.old-{token}")  # the first fallback rename done
    (tmp_path / f".o.new-{token}").mkdir()
    assert not folder.exists()
    write_set(folder, {"a.txt": "new"})
    assert _contents(folder) == {"a.txt": b"new"} and _staging(folder) == []


def test_a_campaign_summary_and_an_export_are_sets_too(tmp_path, monkeypatch):
    rows = [
        {"run": k, "repetition": 0, "controller.alpha": 10 + k, "status": "ok", "max_region_violation": 0.1} for k in range(2)
    ]
    out = tmp_path / "c"
    out.mkdir()
    (out / campaign.JOURNAL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    campaign.write_outputs(rows, out, ["controller.alpha"], 2, {})
    before = _contents(out)
    _fail_at(2, monkeypatch)  # summary.png
    with pytest.raises(campaign.CampaignError, match="No space left on device"):
        campaign.write_outputs(rows[:1], out, ["controller.alpha"], 2, {"interrupted": True})
    assert _contents(out) == before and _staging(out) == []
    assert campaign.read_journal(out) == rows  # the journal is carried over: --resume keeps working
    monkeypatch.undo()
    campaign.write_outputs(rows[:1], out, ["controller.alpha"], 2, {"interrupted": True})
    assert campaign.read_journal(out) == rows and json.loads((out / "summary.json").read_text())["interrupted"] is True

    from swarmshape.codegen import CodegenError

    sc = load_scenario("paper-circle")
    ctrl = tmp_path / "ctrl"
    first = [p.name for p in sc.codegen(ctrl, 4)]
    before = _contents(ctrl)
    _fail_at(len(first) - 1, monkeypatch)
    with pytest.raises(CodegenError, match="No space left on device"):
        sc.codegen(ctrl, 6)
    assert _contents(ctrl) == before and _staging(ctrl) == []


def test_python_save_replaces_the_set_too(tmp_path, runs, monkeypatch):
    folder = tmp_path / "run"
    runs[0].save(folder)
    before = _contents(folder)
    _fail_at(3, monkeypatch)  # result.json (no animation)
    with pytest.raises(output.OutputError):
        runs[1].save(folder)
    assert _contents(folder) == before and _staging(folder) == []
    shutil.rmtree(folder)
