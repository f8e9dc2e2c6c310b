"""Subprocesses of the loopback benchmarks: `uvmsd` commands started with this checkout on the
path, the daemon waited for until it is ready (sd_notify), their JSON event lines read, stopped
cleanly on any exit; free loopback ports."""

from __future__ import annotations

import contextlib
import json
import os
import selectors
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ..errors import ProcessError

ROOT = Path(__file__).resolve().parents[2]


def spawn(*args: str, stdout: Any = subprocess.PIPE, stderr: Any = None,
          env: dict[str, str] | None = None, session: bool = False) -> subprocess.Popen:
    """``python -m uvmsd.cli ARGS`` in the checkout (text pipes; ``env`` adds variables;
    ``session``: in a new session and process group, its id the child's pid, as a terminal or
    systemd starts it)."""
    environ = dict(os.environ, **(env or {}))
    environ["PYTHONPATH"] = str(ROOT) + os.pathsep + environ.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "uvmsd.cli", *args], env=environ, cwd=ROOT,
                            stdout=stdout, stderr=stderr, text=True, start_new_session=session)


def spawn_daemon(*args: str, stdout: Any = subprocess.PIPE, stderr: Any = None,
                 timeout: float = 60.0, session: bool = False) -> subprocess.Popen:
    """``uvmsd run ARGS``, returned once it reports ``READY=1`` over sd_notify (its loop has
    ticked: the backend is open and the joints are commanded), as systemd would see it. The
    simulated ODIN must start after this: its MIT nodes are limp until the daemon puts them in
    motor mode, and an arm powered first falls to its joint limits. Raises ProcessError when
    the daemon ends or is not ready within ``timeout`` s (it is killed then)."""
    with tempfile.TemporaryDirectory(prefix="uvmsd-notify-") as tmp, \
            socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as listener:
        path = str(Path(tmp) / "notify.sock")
        listener.bind(path)
        listener.settimeout(0.2)
        proc = spawn("run", *args, stdout=stdout, stderr=stderr, env={"NOTIFY_SOCKET": path},
                     session=session)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if listener.recv(4096).startswith(b"READY=1"):
                    return proc  # later notifications go nowhere (counted by the daemon)
            except TimeoutError:
                continue
    code = proc.poll()
    stop(proc)
    raise ProcessError(f"uvmsd run {' '.join(args)}: not ready within {timeout:g} s "
                       f"(exit code {code})")


def read_event(proc: subprocess.Popen, event: str, timeout: float) -> dict:
    """The next JSON line of ``proc``'s stdout whose ``event`` is ``event`` (blocking up to
    ``timeout`` s; raises ProcessError when the process ends or the time is up)."""
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                break
            line = proc.stdout.readline()
            if not line:
                break
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(obj, dict) and obj.get("event") == event:
                return obj
    raise ProcessError(f"{proc.args[3] if len(proc.args) > 3 else proc.args}: no {event!r} "
                       f"line (exit code {proc.poll()})")


def stop(proc: subprocess.Popen | None, event: str | None = None, timeout: float = 10.0) -> dict:
    """SIGTERM ``proc`` (reading its final ``event`` line when it has a stdout pipe), then
    SIGKILL after ``timeout`` s; closes its pipe. Never raises."""
    out: dict = {}
    if proc is None:
        return out
    try:
        if proc.poll() is None:
            proc.terminate()
            if event is not None and proc.stdout is not None:
                with contextlib.suppress(RuntimeError, ValueError, OSError):
                    out = read_event(proc, event, timeout)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    finally:
        if proc.stdout is not None:
            with contextlib.suppress(OSError):
                proc.stdout.close()
    return out


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port free on 127.0.0.1 now (``kind`` SOCK_STREAM or SOCK_DGRAM)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def daemon_summary(stdout: str) -> dict:
    """The exit summary `uvmsd run --json` printed last (``{}`` when there is none)."""
    for line in reversed(stdout.splitlines()):
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(line)
            if isinstance(obj, dict) and "ticks" in obj:
                return obj
    return {}
