"""A bus simulator in its own process, its methods called over a pipe.

The fault rig's CAN hub and MAVLink proxy are the buses between the daemon and the simulated
ODIN. In the process of a test runner they stall whenever that process collects garbage or
another of its threads holds the GIL: a pytest process of 500 MB paused them for 0.1-0.7 s at
a time, a bus fault nobody asked for (the arm fell limp under its nodes' 0.1 s command
timeout). :class:`Remote` runs ``factory(**kwargs).start()`` in a child interpreter (a small
heap, its own GIL) and forwards method calls to it: ``Remote(CanHub, port=0).set_faults(f)``.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import socket
import subprocess
import sys
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from uvmsd.errors import ProcessError

START_TIMEOUT_S = 30.0  # s for the child to import and start (a loaded 2-core machine)
CALL_TIMEOUT_S = 10.0
ROOT = Path(__file__).resolve().parents[1]


def _serve(conn: Connection) -> None:
    """The child: read ``(factory, kwargs, attrs)``, start the object, report ``attrs``, then
    answer calls until told to stop (``None``) or the parent is gone (EOF); stop the object
    either way."""
    factory, kwargs, attrs = conn.recv()
    try:
        obj = factory(**kwargs).start()
    except Exception as e:  # reported to the parent, which raises it
        conn.send((False, f"{type(e).__name__}: {e}"))
        return
    try:
        conn.send((True, {a: getattr(obj, a) for a in attrs}))
        while True:
            try:
                call = conn.recv()
            except EOFError:
                return
            if call is None:
                return
            name, args, kw = call
            try:
                result = getattr(obj, name)(*args, **kw)
            except Exception as e:  # a bad argument is the caller's error, not the child's
                conn.send((False, f"{type(e).__name__}: {e}"))
                continue
            try:
                conn.send((True, result))  # pickled whole before anything is written
            except (pickle.PicklingError, TypeError, AttributeError):
                conn.send((True, repr(result)))
    finally:
        obj.stop()


class Remote:
    """``factory(**kwargs).start()`` in a child process; ``attrs`` (e.g. ``port``) read once
    after the start; any other attribute is a method of the object, called in the child
    (arguments and result pickled; a result that does not pickle comes back as its repr; an
    exception comes back as :class:`~uvmsd.errors.ProcessError`). :meth:`stop` stops the
    object and the child."""

    def __init__(self, factory: Callable[..., Any], attrs: tuple[str, ...] = ("port",),
                 **kwargs: Any):
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        # a fresh interpreter (not multiprocessing's spawn, which re-runs the caller's main)
        self._proc = subprocess.Popen([sys.executable, "-m", "sim.remote", str(theirs.fileno())],
                                      pass_fds=(theirs.fileno(),), env=env, cwd=ROOT)
        theirs.close()
        self._sock = ours
        self._conn = Connection(ours.fileno())
        self._name = getattr(factory, "__name__", str(factory))
        try:
            self._conn.send((factory, kwargs, attrs))
            self.attrs: dict[str, Any] = self._reply(START_TIMEOUT_S, "start")
        except BaseException:
            self.stop()
            raise
        for a, v in self.attrs.items():
            setattr(self, a, v)

    def _reply(self, timeout: float, what: str) -> Any:
        if not self._conn.poll(timeout):
            raise ProcessError(f"{self._name} ({what}): no answer from its process in "
                               f"{timeout:g} s")
        try:
            ok, value = self._conn.recv()
        except EOFError:
            raise ProcessError(f"{self._name} ({what}): its process ended "
                               f"(exit {self._proc.poll()})") from None
        if not ok:
            raise ProcessError(f"{self._name} ({what}): {value}")
        return value

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name.startswith("_"):
            raise AttributeError(name)

        def call(*args: Any, **kw: Any) -> Any:
            self._conn.send((name, args, kw))
            return self._reply(CALL_TIMEOUT_S, name)
        return call

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the object and end its process (killed if it does not end; safe twice)."""
        if self._proc.poll() is None:
            with contextlib.suppress(OSError):
                self._conn.send(None)
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout)
        if not self._conn.closed:
            self._conn.close()  # closes the socket's descriptor
            self._sock.detach()


if __name__ == "__main__":
    from sim.priority import BUS_PRIORITY, as_hardware

    as_hardware(BUS_PRIORITY)  # a bus: hardware, before any thread starts
    _serve(Connection(int(sys.argv[1])))
