"""What a dead worker was doing: ``qstore serve --workers N`` replaces a worker that dies (a
fault in a compiled kernel, the kernel's OOM killer) and logs the requests it had in flight.

Each worker notes its requests in flight in a small file of fixed slots, mapped into memory
(a note costs a copy into the mapping, no system call); the pages outlive the process however
it ends, so the supervisor — uvicorn's, which restarts dead workers, extended here to read the
notes — logs a dead worker's last requests at ``error`` before it starts the replacement.
"""

from __future__ import annotations

import logging
import mmap
import os
import tempfile
import time
from pathlib import Path
from socket import socket

from starlette.types import ASGIApp, Receive, Scope, Send
from uvicorn import Config
from uvicorn.supervisors import Multiprocess

NOTES_DIR = "QSTORE_INFLIGHT_DIR"
"""Where the workers keep their notes, a file each named by its pid: a temporary directory
the supervisor makes, unless this is set."""
SLOTS = 128
SLOT_BYTES = 256
log = logging.getLogger("uvicorn.error")


class Notes:
    """One process's requests in flight, a slot each (past :data:`SLOTS` at once, unnoted)."""

    def __init__(self, path: Path) -> None:
        with open(path, "w+b") as file:
            file.truncate(SLOTS * SLOT_BYTES)
            self.map = mmap.mmap(file.fileno(), SLOTS * SLOT_BYTES)
        self.free = list(range(SLOTS - 1, -1, -1))

    def start(self, what: str) -> int | None:
        if not self.free:
            return None
        slot = self.free.pop()
        data = what.encode("utf-8", "replace")[:SLOT_BYTES - 1]
        at = slot * SLOT_BYTES
        self.map[at:at + SLOT_BYTES] = data.ljust(SLOT_BYTES, b"\0")
        return slot

    def end(self, slot: int) -> None:
        self.map[slot * SLOT_BYTES] = 0
        self.free.append(slot)


def read_notes(path: Path) -> list[str]:
    """The requests noted in flight in ``path`` (a dead worker's), oldest slot first."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    slots = (data[at:at + SLOT_BYTES] for at in range(0, len(data), SLOT_BYTES))
    return [s.split(b"\0", 1)[0].decode("utf-8", "replace") for s in slots if s[:1] != b"\0"]


def describe(scope: Scope) -> str:
    query = scope.get("query_string", b"").decode("latin-1")
    client = scope.get("client") or ("?", 0)
    started = time.strftime("%H:%M:%S", time.gmtime())
    return (f"{scope['method']} {scope['path']}{'?' + query if query else ''} "
            f"from {client[0]} since {started} UTC")


class NoteRequests:
    """ASGI middleware of a supervised worker: notes each request while it runs."""

    def __init__(self, app: ASGIApp, directory: str) -> None:
        self.app = app
        self.notes = Notes(Path(directory) / str(os.getpid()))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        slot = self.notes.start(describe(scope))
        try:
            await self.app(scope, receive, send)
        finally:
            if slot is not None:
                self.notes.end(slot)


class Supervisor(Multiprocess):
    """uvicorn's supervisor (it restarts a worker that died or stopped answering its pings),
    logging what each dead worker had in flight."""

    def __init__(self, config: Config, sockets: list[socket]) -> None:
        given = os.environ.get(NOTES_DIR)
        self.made: tempfile.TemporaryDirectory[str] | None = None
        if given:
            self.notes_dir = Path(given)
            self.notes_dir.mkdir(parents=True, exist_ok=True)
        else:
            self.made = tempfile.TemporaryDirectory(prefix="qstore-inflight-")
            self.notes_dir = Path(self.made.name)
        os.environ[NOTES_DIR] = str(self.notes_dir)  # read by the workers it spawns
        super().__init__(config, sockets)

    def keep_subprocess_alive(self) -> None:
        before = list(self.processes)
        super().keep_subprocess_alive()
        for process in before:
            if process in self.processes:
                continue
            path = self.notes_dir / str(process.pid)
            requests = read_notes(path)
            path.unlink(missing_ok=True)
            log.error("worker %s died (exit code %s) with %d request(s) in flight%s; a new "
                      "worker replaces it", process.pid, process.exitcode, len(requests),
                      "".join(f"\n  {r}" for r in requests))

    def run(self) -> None:
        try:
            super().run()
        finally:
            if self.made is not None:
                self.made.cleanup()
