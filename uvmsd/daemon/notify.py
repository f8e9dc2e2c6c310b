"""systemd notification without dependencies (``sd_notify(3)``'s protocol).

A datagram to the AF_UNIX socket in ``$NOTIFY_SOCKET`` (a leading ``@`` = the abstract
namespace): ``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``. Without the variable
every call is a no-op, so the daemon runs the same under systemd and from a shell. The watchdog
interval comes from ``$WATCHDOG_USEC`` (honoured only when ``$WATCHDOG_PID`` is unset or ours);
the daemon feeds it at half that interval, and only while the loop is healthy.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """One ``NOTIFY_SOCKET`` datagram socket; ``send`` never raises nor blocks (a full socket
    queue drops the message and counts it in ``errors``; not real-time)."""

    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + address[1:] if address.startswith("@") else address
        self.sock: socket.socket | None = None
        self.errors = 0
        if self.address:
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self.sock.setblocking(False)  # a full queue drops the message, never stalls
            except OSError:
                self.sock = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 and mine else 0.0

    @property
    def enabled(self) -> bool:
        """True under systemd (``NOTIFY_SOCKET`` set)."""
        return self.sock is not None

    def send(self, **fields: object) -> bool:
        """Send ``KEY=value`` lines, e.g. ``send(READY=1, STATUS="HOLD")``; False if it failed."""
        if self.sock is None:
            return False
        text = "\n".join(f"{k}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        try:
            self.sock.sendto(text.encode(), self.address)
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str = "") -> bool:
        return self.send(READY=1, STATUS=status) if status else self.send(READY=1)

    def status(self, status: str) -> bool:
        return self.send(STATUS=status)

    def watchdog(self) -> bool:
        return self.send(WATCHDOG=1)

    def stopping(self, status: str = "") -> bool:
        return self.send(STOPPING=1, STATUS=status) if status else self.send(STOPPING=1)

    def close(self) -> None:
        """Close the socket; safe twice."""
        if self.sock is not None:
            self.sock.close()
            self.sock = None
