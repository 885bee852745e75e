"""Worker pools (pake/workers.py, used by evaluate and eval-llc): a terminal's Ctrl-C, which
reaches every process of the foreground group, gives one line from the parent and no worker
tracebacks; workers end with their parent, also when it is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from helpers import REPO, default_sigint

# The parent as `pake evaluate` runs it: main() around a pool of sleeping workers.
SCRIPT = """
import sys, time
from pake.workers import worker_pool

def work(seconds):
    time.sleep(seconds)
    return seconds

def run():
    with worker_pool(2) as pool:
        print(" ".join(str(p.pid) for p in pool._pool), flush=True)
        pool.map(work, [60, 60])

try:
    run()
except KeyboardInterrupt:
    print("interrupted: partial work is kept", file=sys.stderr)
    sys.exit(130)
"""
WAIT_S = 20.0  # generous on a loaded 2-core machine; a passing run takes about a second


def _start(tmp_path) -> tuple[subprocess.Popen, list[int]]:
    script = tmp_path / "pool.py"
    script.write_text(SCRIPT)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, str(script)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        preexec_fn=default_sigint,
    )
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    time.sleep(0.5)  # the workers are inside their task
    return proc, pids


def _gone(pid: int) -> bool:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie of a reaped parent's child counts as gone
            with open(f"/proc/{pid}/stat") as f:
                if f.read().split(")")[-1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.1)
    return False


def test_ctrl_c_is_one_line_and_ends_the_workers(tmp_path):
    proc, workers = _start(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C does: the whole group
    _, err = proc.communicate(timeout=WAIT_S)
    assert proc.returncode == 130
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines() == ["interrupted: partial work is kept"]
    assert all(_gone(pid) for pid in workers)


def test_workers_die_with_a_killed_parent(tmp_path):
    proc, workers = _start(tmp_path)
    proc.kill()
    proc.communicate(timeout=WAIT_S)
    assert all(_gone(pid) for pid in workers)


def test_the_stages_run_their_workers_in_such_pools():
    # pake evaluate's episode runner (and the HLC's validation) lives in pake/eval/episodes.py.
    for path in ("stages/eval_llc.py", "pake/eval/episodes.py"):
        source = (REPO / path).read_text()
        assert "worker_pool(" in source and ".Pool(" not in source, path
    assert ".Pool(" not in (REPO / "stages" / "evaluate.py").read_text()
