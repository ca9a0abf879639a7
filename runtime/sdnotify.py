"""systemd ``sd_notify`` over ``$NOTIFY_SOCKET``, in a few lines of stdlib.

Unlike the ``sdnotify`` package this does not swallow errors (a failed send is
logged and counted) and it honours ``WATCHDOG_USEC``/``WATCHDOG_PID``.  Path
sockets and abstract sockets (``@name``) are both supported.  Sends are
non-blocking datagrams, cheap enough to issue from the control loop itself —
which is the point: only a loop that is still cycling pings the watchdog.
"""

from __future__ import annotations

import os
import socket

import structlog


class Notifier:
    """A connection to systemd's notification socket (a no-op outside systemd)."""

    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self.log = structlog.get_logger("fbpress.sdnotify")
        self.errors = 0
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if addr:
            self._addr = "\0" + addr[1:] if addr.startswith("@") else addr
        self._sock: socket.socket | None = None
        if self._addr is not None:
            self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_s: float | None = None
        if usec.isdigit() and int(usec) > 0 and (not pid or pid == str(os.getpid())):
            self.watchdog_s = int(usec) / 1e6

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def notify(self, message: str) -> bool:
        """Send one notification; False (and logged) if it could not be sent."""
        if self._sock is None:
            return False
        try:
            self._sock.sendto(message.encode(), self._addr)
            return True
        except OSError as exc:
            self.errors += 1
            if self.errors <= 3 or self.errors % 1000 == 0:
                self.log.error("sd_notify_failed", error=str(exc), message=message.split("=")[0], errors=self.errors)
            return False

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
