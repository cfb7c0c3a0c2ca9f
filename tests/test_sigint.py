"""The SIGINT and SIGTERM hold of a run and of its files (sim/sigint.py), SIGTERM as SIGINT
(exit 143) and verify's check children dying with their parent; runs are also interrupted
in test_sim.py (test_sigint_*)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from swarmshape.sim.sigint import HeldSigint
from swarmshape.symbolic.interrupts import Interrupted, exit_status


def _interrupt() -> None:
    os.kill(os.getpid(), signal.SIGINT)


def test_the_first_sigint_is_held_and_a_second_passes_once_allowed():
    before = signal.getsignal(signal.SIGINT)
    with HeldSigint(second_passes=False) as held:
        _interrupt()
        _interrupt()  # still held: the integration has not ended
        assert held.hit
        held.second_passes = True
        with pytest.raises(KeyboardInterrupt):
            _interrupt()
    assert signal.getsignal(signal.SIGINT) is before


def test_nothing_is_held_outside_the_main_thread():
    seen = []

    def work() -> None:
        with HeldSigint() as held:
            seen.append((held.hit, signal.getsignal(signal.SIGINT)))

    before = signal.getsignal(signal.SIGINT)
    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen == [(False, before)]


def test_sigterm_is_held_as_sigint_and_a_second_one_passes_with_its_number():
    before = signal.getsignal(signal.SIGTERM)
    with HeldSigint(second_passes=False) as held:
        os.kill(os.getpid(), signal.SIGTERM)
        assert held.hit and held.signum == signal.SIGTERM and held.name == "SIGTERM"
        held.second_passes = True
        with pytest.raises(Interrupted) as caught:
            os.kill(os.getpid(), signal.SIGTERM)
    assert caught.value.signum == signal.SIGTERM and exit_status(caught.value) == 143
    assert exit_status(KeyboardInterrupt()) == 130
    assert signal.getsignal(signal.SIGTERM) is before


def _gone(pid: int, within: float) -> bool:
    """Whether process ``pid`` ends (or is a zombie nobody reaps yet) within ``within`` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError):
            return True
        if state in ("Z", "X"):
            return True
        time.sleep(0.1)
    return False


_SPINNING_VERIFY = """
import os, sys
from swarmshape import verify
from swarmshape.cli import main

def spin(ctx):
    with open(sys.argv[1] + ".tmp", "w") as fh:
        fh.write(str(os.getpid()))
    os.replace(sys.argv[1] + ".tmp", sys.argv[1])
    while True:
        pass

verify.REGISTRY[[n for n, _ in verify.REGISTRY].index("capacity")] = ("capacity", spin)
sys.exit(main(["verify", "paper-circle", "--only", "capacity", "--budget", "600", "--out", sys.argv[2]]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGKILL])
def test_a_verify_check_dies_with_its_parent(tmp_path, signum):
    # verify killed by SIGTERM leaves no check's child at 100 % CPU, reparented to init.
    pidfile, out = tmp_path / "child.pid", tmp_path / "v"
    proc = subprocess.Popen(
        [sys.executable, "-c", _SPINNING_VERIFY, str(pidfile), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not pidfile.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        child = int(pidfile.read_text())
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert _gone(child, 5.0), f"the check's process {child} still runs"
    if signum == signal.SIGTERM:
        assert proc.returncode == 143 and stderr.strip().splitlines() == ["swarmshape: interrupted (SIGTERM)"], stderr
        assert not out.exists() or not list(out.iterdir())  # no report of a check that was stopped
    else:
        assert proc.returncode == -signal.SIGKILL


@pytest.mark.slow
def test_sigterm_stops_a_run_with_its_partial_results_and_exit_143(tmp_path):
    from swarmshape.cli import main

    assert main(["simulate", "paper-circle-outside", "--duration", "1e-4", "--out", str(tmp_path / "warm")]) == 0
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmshape", "simulate", "paper-circle-outside", "--duration", "20", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not out.is_dir() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(4)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr  # 128 + SIGTERM, as SIGINT's 130
    m = json.loads((out / "result.json").read_text())
    assert m["status"] == "interrupted" and m["reason"].startswith("interrupted (SIGTERM) at t = ")
    assert stdout.startswith(f"paper-circle-outside: {m['reason']}; 100 robots, at the last saved sample"), stdout
    assert not [p for p in out.iterdir() if p.name.startswith(".")] and not list(tmp_path.glob(".o.*"))
