"""The service's allocator keeps what a compose frees for the next one (``app.service.memory``): a
build after the first faults no fresh page in, where glibc's defaults fault most of them in
again each time; its compose pool gives the memory back once it has been idle."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import pytest

from app.service.memory import GiveBackWhenIdle, give_back, keep_freed_memory

BUILDS = """
import json, resource, sys, threading
import numpy as np
from app.service.memory import give_back, keep_freed_memory
took = keep_freed_memory(256 * 2**20) if sys.argv[1] == "tuned" else False
from qstore_lab.bench_scale import grid, term
from app.core.graph import build_graph
g = grid("dag", 300_000)
terms = [term(g, seed).model_edges(1.0) for seed in (1, 2)]
faults = []
def builds():  # in a thread started after the tuning, as the service's compose threads are
    for _ in range(4):
        before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
        build_graph(terms, g["n_actions"], 0, np.array([g["goal"]]))
        faults.append(resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before)
thread = threading.Thread(target=builds)
thread.start()
thread.join()
print(json.dumps({"took": took, "faults": faults}))
"""


def page_faults(how: str) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", BUILDS, how], check=True, capture_output=True,
                          text=True)
    out: dict[str, object] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="tunes glibc's malloc")
def test_builds_after_the_first_reuse_the_freed_memory() -> None:
    tuned, default = page_faults("tuned"), page_faults("default")
    assert tuned["took"] is True and default["took"] is False
    first, second, *settled = tuned["faults"]  # type: ignore[misc]
    # the second build may still grow the heap by what the first's holes could not hold;
    # from the third on, none faults a page in
    assert first > 1000 and second < first // 4 and max(settled) < first // 20, tuned
    # the control: without the tuning, the same builds fault pages in again
    assert min(default["faults"][1:]) > max(settled), (tuned, default)  # type: ignore[index]


def test_zero_leaves_the_allocator_as_it_is() -> None:
    assert keep_freed_memory(0) is False


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc_trim")
def test_give_back_trims_the_heap() -> None:
    assert give_back() is True


IDLE = """
import json, os, sys, time
import numpy as np
from app.service.memory import GiveBackWhenIdle, keep_freed_memory
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
idle, wait, keep_mb = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
assert keep_freed_memory(keep_mb * 2**20)
pool = GiveBackWhenIdle(2, idle)
def job():  # 300 MB written and freed, as a compose's arrays are
    return int(np.ones(300 * 2**20 // 8)[-1])
base = rss()
pool.submit(job).result()
kept = rss() - base
deadline = time.monotonic() + wait
while time.monotonic() < deadline and not pool.given_back:
    time.sleep(0.02)
print(json.dumps({"kept": kept, "after": rss() - base, "given_back": pool.given_back}))
pool.shutdown()
"""


def idle_run(idle: float, wait: float, keep_mb: int = 1024) -> dict[str, int]:
    done = subprocess.run([sys.executable, "-c", IDLE, str(idle), str(wait), str(keep_mb)],
                          check=True, capture_output=True, text=True)
    out: dict[str, int] = json.loads(done.stdout.strip().splitlines()[-1])
    return out


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="tunes glibc's malloc")
def test_the_pool_keeps_what_a_job_freed_until_it_has_been_idle() -> None:
    out = idle_run(idle=0.2, wait=30)
    assert out["kept"] > 250 * 2**20, out  # the freed 300 MB stayed for the next job
    assert out["given_back"] == 1 and out["after"] < 50 * 2**20, out


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="tunes glibc's malloc")
def test_an_idle_of_zero_keeps_the_memory() -> None:
    out = idle_run(idle=0, wait=1, keep_mb=4096)  # past glibc's int: never trimmed
    assert out["given_back"] == 0 and out["after"] > 250 * 2**20, out


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc_trim")
def test_the_pool_gives_back_only_once_no_job_runs() -> None:
    release = threading.Event()
    with GiveBackWhenIdle(2, idle=0.05) as pool:
        long = pool.submit(release.wait, 60)
        pool.submit(lambda: None).result()  # one job done, the other still running
        time.sleep(0.5)  # ten idle periods
        assert not long.done() and pool.given_back == 0
        release.set()
        long.result()
        wait_for(lambda: pool.given_back == 1)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc_trim")
def test_a_job_cancelled_before_it_ran_leaves_the_pool_idle() -> None:
    release = threading.Event()
    with GiveBackWhenIdle(1, idle=0.05) as pool:
        first = pool.submit(release.wait, 60)
        queued = pool.submit(lambda: None)
        assert queued.cancel()  # as a request whose client went away
        release.set()
        first.result()
        wait_for(lambda: pool.given_back == 1)


def wait_for(condition: Callable[[], bool], seconds: float = 30) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "not within 30 s"
        time.sleep(0.02)
