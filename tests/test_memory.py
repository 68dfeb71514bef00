"""The service's allocator keeps what a compose frees for the next one (``app.memory``): a
build after the first faults no fresh page in, where glibc's defaults fault most of them in
again each time."""

from __future__ import annotations

import json
import platform
import subprocess
import sys

import pytest

from app.memory import give_back, keep_freed_memory

BUILDS = """
import json, resource, sys, threading
import numpy as np
from app.memory import give_back, keep_freed_memory
took = keep_freed_memory(256 * 2**20) if sys.argv[1] == "tuned" else False
from app.experiments.bench_scale import grid, term
from app.graph import ModelEdges, build_graph
g = grid("dag", 300_000)
terms = [ModelEdges(t.src, t.action, t.dst, t.q, t.reward, t.visits, 1.0)
         for t in (term(g, 1), term(g, 2))]
faults = []
def builds():  # in a thread started after the tuning, as the service's compose threads are
    for _ in range(3):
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
    first, *again = tuned["faults"]  # type: ignore[misc]
    assert first > 1000 and max(again) < first // 20, tuned
    # the control: without the tuning, the same builds fault pages in again
    assert min(default["faults"][1:]) > max(again), (tuned, default)  # type: ignore[index]


def test_zero_leaves_the_allocator_as_it_is() -> None:
    assert keep_freed_memory(0) is False


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc_trim")
def test_give_back_trims_the_heap() -> None:
    assert give_back() is True
