"""``/health`` latency while many clients page a large model's edges (issue 18).

The load: one model of ``n_edges`` edges on a running server, ``readers`` client threads
paging ``GET /models/{id}/edges?limit=10000`` back to back, spread over ``reader_processes``
processes, while a process of its own probes ``/health`` every ``probe_every`` seconds. The
probe has a process to itself so that what it measures is the server's latency, not a wait
for its own process's GIL, which 64 reader threads decoding ~0.7 MB pages beside it would hold.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.queues import Queue
from multiprocessing.synchronize import Barrier
from typing import Any

import httpx
import orjson

PAGE = 10_000


def seed_chain(base_url: str, n_edges: int) -> int:
    """A model of ``n_edges`` edges (a chain) on a fresh env ``chain``; its id."""
    with httpx.Client(base_url=base_url, timeout=120) as http:
        http.post("/envs", json={"name": "chain", "n_states": n_edges + 1,
                                 "n_actions": 1}).raise_for_status()
        model: int = http.post("/envs/chain/models", json={
            "task": "t", "algorithm": "external", "gamma": 0.9}).json()["id"]
        body = b"".join(json.dumps({"src": s, "action": 0, "dst": s + 1, "q": 1.0,
                                    "reward": 0.5}).encode() + b"\n" for s in range(n_edges))
        http.post(f"/models/{model}/edges", content=body,
                  headers={"content-type": "application/x-ndjson"}).raise_for_status()
    return model


Measured = tuple[Counter[int | str], list[float]]
"""The statuses a client process got (for a request with no answer, the error's name) and the
wall times it measured."""


def _read(base_url: str, model: int, threads: int, stop: float) -> Measured:
    """``threads`` readers paging the model's edges until ``stop`` (monotonic): each 200's
    wall time."""
    statuses: Counter[int | str] = Counter()
    times: list[float] = []
    lock = threading.Lock()

    def read() -> None:
        with httpx.Client(base_url=base_url, timeout=60) as c:
            cursor: str | None = None
            while time.monotonic() < stop:
                params: dict[str, str | int] = {"limit": PAGE}
                if cursor:
                    params["cursor"] = cursor
                t0 = time.monotonic()
                try:
                    r = c.get(f"/models/{model}/edges", params=params)
                except httpx.TransportError as exc:
                    with lock:
                        statuses[type(exc).__name__] += 1
                    continue
                took = time.monotonic() - t0
                cursor = _next_cursor(r.content) if r.status_code == 200 else None
                with lock:
                    statuses[r.status_code] += 1
                    if r.status_code == 200:
                        times.append(took)

    pool = [threading.Thread(target=read) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return statuses, times


def _probe(base_url: str, every: float, stop: float) -> Measured:
    """``GET /health`` every ``every`` seconds until ``stop`` (monotonic): each probe's wall
    time."""
    statuses: Counter[int | str] = Counter()
    times: list[float] = []
    with httpx.Client(base_url=base_url, timeout=60) as c:
        while time.monotonic() < stop:
            t0 = time.monotonic()
            try:
                statuses[c.get("/health").status_code] += 1
            except httpx.TransportError as exc:
                statuses[type(exc).__name__] += 1
            times.append(time.monotonic() - t0)
            time.sleep(every)
    return statuses, times


def _next_cursor(page: bytes) -> str | None:
    """The page's ``next_cursor``, read from its tail: decoding a whole 10 000-edge page costs
    the load's own processes the cores the server needs on a shared host."""
    tail = page[page.rindex(b'"next_cursor":') + 14:].rstrip(b"} \n")
    return None if tail == b"null" else str(orjson.loads(tail))


def _client(job: Callable[..., Measured], args: tuple[Any, ...], seconds: float,
            ready: Barrier, out: Queue[Measured]) -> None:
    """One client process: starts its clock once every client process is up (importing
    this module's callers takes seconds on a loaded machine), so that all measure the same
    window."""
    ready.wait()
    out.put(job(*args, time.monotonic() + seconds))


def _quantile(sorted_times: list[float], q: float) -> float:
    return sorted_times[min(len(sorted_times) - 1, int(q * len(sorted_times)))]


@dataclass
class LoadResult:
    seconds: float
    probe_statuses: Counter[int | str] = field(default_factory=Counter)
    probe_times: list[float] = field(default_factory=list)
    """Sorted."""
    read_statuses: Counter[int | str] = field(default_factory=Counter)
    read_times: list[float] = field(default_factory=list)
    """Sorted, of the reads answered 200."""

    def probe_ms(self, q: float) -> float:
        return _quantile(self.probe_times, q) * 1000

    def read_ms(self, q: float) -> float:
        return _quantile(self.read_times, q) * 1000 if self.read_times else float("nan")

    @property
    def reads_per_s(self) -> float:
        return sum(self.read_statuses.values()) / self.seconds

    def row(self) -> dict[str, object]:
        """The measurement as a JSON-ready record (times in ms)."""
        return {"probes": len(self.probe_times), "probe_statuses": dict(self.probe_statuses),
                "p50_ms": round(self.probe_ms(0.5), 1), "p99_ms": round(self.probe_ms(0.99), 1),
                "max_ms": round(self.probe_times[-1] * 1000, 1),
                "reads": dict(self.read_statuses), "reads_per_s": round(self.reads_per_s, 1),
                "read_p50_ms": round(self.read_ms(0.5), 1), "load": os.getloadavg()}


def run_load(base_url: str, model: int, readers: int = 64, reader_processes: int = 4,
             seconds: float = 12.0, probe_every: float = 0.05) -> LoadResult:
    """The load above, against a server already running at ``base_url``."""
    spawn = multiprocessing.get_context("spawn")
    ready = spawn.Barrier(reader_processes + 1)
    reads: Queue[Measured] = spawn.Queue()
    probes: Queue[Measured] = spawn.Queue()
    per = [readers // reader_processes + (i < readers % reader_processes)
           for i in range(reader_processes)]
    procs = [spawn.Process(target=_client, args=(_read, (base_url, model, n), seconds, ready,
                                                 reads)) for n in per]
    procs.append(spawn.Process(target=_client, args=(
        _probe, (base_url, probe_every), seconds, ready, probes)))
    for p in procs:
        p.start()
    result = LoadResult(seconds)
    for _ in per:
        statuses, times = reads.get()
        result.read_statuses.update(statuses)
        result.read_times.extend(times)
    result.probe_statuses, result.probe_times = probes.get()
    for p in procs:
        p.join()
    result.probe_times.sort()
    result.read_times.sort()
    return result
