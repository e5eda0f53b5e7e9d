"""Shared helpers: the repository, the command-line binary and its JSON output."""

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _binary() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))
    exe = Path(os.environ.get("TRAJBENCH_BIN", target / "release" / "trajbench"))
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release", "--bin", "trajbench"], cwd=ROOT, check=True)
    return exe


BIN = _binary()


def cli(*args, check=True):
    """Runs the command line from the repository root; returns the CompletedProcess."""
    r = subprocess.run([str(BIN), *map(str, args)], cwd=ROOT, capture_output=True, text=True)
    if check and r.returncode != 0:
        raise AssertionError(f"trajbench {' '.join(map(str, args))} failed: {r.stderr}")
    return r


def cli_json(*args):
    return json.loads(cli(*args, "--format", "json").stdout)


def cli_error(*args) -> str:
    """The one-line message (without `error: `) of a command that must fail."""
    r = cli(*args, check=False)
    assert r.returncode == 2, r.stdout + r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert line.startswith("error: "), line
    return line[len("error: "):]


def write_gain(path: Path, k) -> Path:
    """A gain file with every float written exactly (repr round-trips)."""
    path.write_text("".join(",".join(repr(float(v)) for v in row) + "\n" for row in k))
    return path


@pytest.fixture
def root():
    return ROOT


@pytest.fixture
def ctrl_c():
    """Python's Ctrl-C handler, installed as in an interactive session (a shell starts
    background jobs with SIGINT ignored, and Python then installs none)."""
    import signal

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def interrupt_after(seconds):
    """Sends this process SIGINT (what Ctrl-C sends) after ``seconds``; cancel the
    returned timer when the call has returned."""
    import signal
    import threading

    timer = threading.Timer(seconds, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    return timer
