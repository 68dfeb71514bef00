"""Every bad body is a 4xx, on both databases: the bodies that used to raise past the parsers
(an NDJSON line nested 3 000 deep, a ``.npy`` header dict left open, a ``.npz`` member with a
compression method, encryption flag or zip version :mod:`zipfile` does not take) are 422
problems naming what was wrong, nothing is stored, and the keep-alive connection carries the
next request. Hypothesis then mutates good NDJSON, ``.npy``, ``.npz`` and JSON bodies: none
gets a 5xx."""

from __future__ import annotations

import http.client
import json
import struct
from urllib.parse import urlsplit

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers import ndjson, stored_counts
from tests.service.api.store_helpers import new_model, npy, npz, register

N_STATES, N_ACTIONS = 4, 2
NEXT = np.array([[1, 2], [3, -1], [3, 3], [-1, -1]])
GOOD_NPZ = npz(q=np.ones((N_STATES, N_ACTIONS)), next_state=NEXT)
GOOD_NPY = npy(np.ones((N_STATES, N_ACTIONS)))
GOOD_JSON = json.dumps({"q": [[1.0, 2.0]] * N_STATES, "next_state": NEXT.tolist(),
                        "reward": [[0.5, None]] * N_STATES}).encode()
GOOD_NDJSON = ndjson([{"src": 0, "action": 0, "dst": 1, "q": 1.5, "reward": 1.0},
                      {"src": 1, "action": 0, "dst": 3, "q": 2.0, "visits": 3}])
MUTATIONS = settings(max_examples=40, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture,
                                            HealthCheck.too_slow])


def _central_directory_patched(offset: int, value: int) -> bytes:
    """GOOD_NPZ with a 2-byte field of its first central-directory entry set to ``value``."""
    body = bytearray(GOOD_NPZ)
    entry = body.find(b"PK\x01\x02")
    struct.pack_into("<H", body, entry + offset, value)
    return bytes(body)


def _unclosed_npy() -> bytes:
    header = b"{'descr': '<f8', 'fortran_order': False, 'shape': (4, 2), ".ljust(117) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header


class Connection:
    """One kept-alive HTTP/1.1 connection: each request must come back on the same socket."""

    def __init__(self, base_url: str) -> None:
        address = urlsplit(base_url)
        self.http = http.client.HTTPConnection(address.hostname, address.port, timeout=30)
        self.socket: object = None

    def send(self, method: str, path: str, body: bytes, content_type: str
             ) -> tuple[int, dict[str, object]]:
        self.http.request(method, path, body=body, headers={"Content-Type": content_type})
        response = self.http.getresponse()
        payload = response.read()
        if self.socket is None:
            self.socket = self.http.sock
        assert self.http.sock is self.socket, "the connection was dropped"
        media = response.getheader("Content-Type", "")
        if response.status >= 400:
            assert media == "application/problem+json", (response.status, media, payload)
        return response.status, json.loads(payload) if payload else {}

    def close(self) -> None:
        self.http.close()


@pytest.fixture
def model(client, new_name) -> int:
    env = new_name("bad")
    register(client.http, env, N_STATES, N_ACTIONS, [3])
    return int(new_model(client.http, env)["id"])


@pytest.fixture
def conn(server):
    connection = Connection(server.base_url)
    yield connection
    connection.close()


@pytest.mark.parametrize(("body", "content_type", "words"), [
    (b"[" * 3_000 + b"]" * 3_000 + b"\n", "application/x-ndjson", "not valid JSON"),
    (_unclosed_npy(), "application/x-npy", "not a readable .npy"),
    (_central_directory_patched(10, 9), "application/x-npz", "compression method"),
    (_central_directory_patched(8, 1), "application/x-npz", "encrypted"),
    (_central_directory_patched(6, 99), "application/x-npz", "zip file version"),
    (b"[" * 100_000 + b"]" * 100_000, "application/json", "not valid JSON"),
], ids=["ndjson-3000-deep", "npy-unclosed-header", "npz-method-9", "npz-encrypted",
        "npz-zip-version", "json-100000-deep"])
def test_a_body_that_broke_the_parsers_is_a_422_on_a_kept_alive_connection(
        server, conn, model, body, content_type, words):
    before = stored_counts(server.database_url)
    ndjson_body = content_type == "application/x-ndjson"
    path = f"/models/{model}/edges" if ndjson_body else f"/models/{model}/qtable"
    status, problem = conn.send("POST" if ndjson_body else "PUT", path, body, content_type)
    assert status == 422, problem
    assert words in str(problem["detail"]), problem
    if ndjson_body:
        assert problem["line"] == 1
    assert stored_counts(server.database_url) == before
    # the same connection takes the next request
    status, out = conn.send("PUT", f"/models/{model}/qtable", GOOD_NPZ, "application/x-npz")
    assert status == 200 and out["n_edges"] == 5, out


def mutated(seed: bytes) -> st.SearchStrategy[bytes]:
    """``seed`` with a few bytes overwritten, inserted or cut, and maybe truncated."""
    edit = st.tuples(st.sampled_from(["set", "insert", "delete"]),
                     st.integers(0, len(seed) - 1), st.integers(0, 255))

    def apply(edits: list[tuple[str, int, int]], keep: int) -> bytes:
        body = bytearray(seed)
        for kind, at, value in edits:
            at = min(at, len(body) - 1)
            if kind == "set" and body:
                body[at] = value
            elif kind == "insert":
                body.insert(at, value)
            elif body:
                del body[at]
        return bytes(body[:keep])

    return st.builds(apply, st.lists(edit, min_size=1, max_size=6),
                     st.integers(1, len(seed) + 8))


@pytest.mark.parametrize(("seed", "content_type"), [
    (GOOD_NDJSON, "application/x-ndjson"), (GOOD_NPY, "application/x-npy"),
    (GOOD_NPZ, "application/x-npz"), (GOOD_JSON, "application/json"),
], ids=["ndjson", "npy", "npz", "json"])
def test_mutated_bodies_are_never_a_5xx(server, conn, model, seed, content_type):
    ndjson_body = content_type == "application/x-ndjson"
    path = f"/models/{model}/edges" if ndjson_body else f"/models/{model}/qtable"
    seen: set[int] = set()

    @MUTATIONS
    @given(body=mutated(seed))
    def check(body: bytes) -> None:
        status, problem = conn.send("POST" if ndjson_body else "PUT", path, body, content_type)
        assert status < 500, (status, problem, body[:200])
        seen.add(status)

    check()
    assert 422 in seen  # the mutations did reach the parsers' refusals
