"""``POST /models/{id}/edges``: streamed NDJSON, all or nothing, idempotent; every bad input."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import httpx
import pytest

from app.sdk.server_process import running_server
from tests.helpers import (
    NDJSON,
    Server,
    assert_problem,
    eventually,
    is_sqlite,
    ndjson,
    post_edges,
    query,
    stored_counts,
    stored_edges,
)

N_STATES, N_ACTIONS = 10, 3
SMALL_BATCH = 7
"""Lines per batch of the dedicated server: one request spans many batches."""


def edge(src, action, dst, q, reward=None, visits=None):
    e = {"src": src, "action": action, "dst": dst, "q": q}
    if reward is not None:
        e["reward"] = reward
    if visits is not None:
        e["visits"] = visits
    return e


GOOD = [edge(0, 0, 1, 1.5, 0.5, 3), edge(1, 1, 2, -2.0, -1.0, 1), edge(2, 2, 9, 4.0)]


def new_model(http: httpx.Client, env_name: str, n_states: int = N_STATES,
              n_actions: int = N_ACTIONS) -> int:
    r = http.post("/envs", json={"name": env_name, "n_states": n_states,
                                 "n_actions": n_actions, "goals": [n_states - 1]})
    assert r.status_code == 201, r.text
    r = http.post(f"/envs/{env_name}/models",
                  json={"task": "t", "algorithm": "external", "gamma": 0.9})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture
def model(client, new_name) -> int:
    return new_model(client.http, new_name("ingest"))


# -- the happy path --------------------------------------------------------------------------


def test_ingest_stores_the_edges(client, server, model):
    response = post_edges(client.http, model, ndjson(GOOD))
    assert response.status_code == 200, response.text
    assert response.json() == {"model": model, "accepted": 3}
    assert stored_edges(server.database_url, model) == [
        (0, 0, 1, 1.5, 0.5, 3), (1, 1, 2, -2.0, -1.0, 1), (2, 2, 9, 4.0, None, 0),
    ]
    got = client.get_model(model)
    assert got["n_edges"] == 3 and got["revision"] == 1 and got["status"] == "training"


def test_ingest_is_idempotent(client, server, model):
    body = ndjson(GOOD)
    first = post_edges(client.http, model, body).json()
    rows = stored_edges(server.database_url, model)
    counts = stored_counts(server.database_url)
    second = post_edges(client.http, model, body).json()
    assert first == second == {"model": model, "accepted": 3}
    assert stored_edges(server.database_url, model) == rows
    assert stored_counts(server.database_url) == counts


def test_later_batch_sets_absolute_values(client, server, model):
    post_edges(client.http, model, ndjson(GOOD))
    update = [edge(0, 0, 1, 7.25, 2.0, 10), edge(2, 2, 9, 5.0, 1.0, 4), edge(3, 0, 4, 0.0)]
    assert post_edges(client.http, model, ndjson(update)).json()["accepted"] == 3
    assert stored_edges(server.database_url, model) == [
        (0, 0, 1, 7.25, 2.0, 10), (1, 1, 2, -2.0, -1.0, 1), (2, 2, 9, 5.0, 1.0, 4),
        (3, 0, 4, 0.0, None, 0),
    ]
    # an edge that names no reward any more has none: the values are the latest, not merged
    post_edges(client.http, model, ndjson([edge(0, 0, 1, 7.5)]))
    assert stored_edges(server.database_url, model)[0] == (0, 0, 1, 7.5, None, 0)


def test_repeated_edge_in_one_request_keeps_the_last(client, server, model):
    body = ndjson([edge(0, 0, 1, 1.0, 1.0, 1), edge(0, 0, 1, 2.0, 3.0, 2)])
    assert post_edges(client.http, model, body).json()["accepted"] == 2  # lines, not edges
    assert stored_edges(server.database_url, model) == [(0, 0, 1, 2.0, 3.0, 2)]


def test_blank_lines_crlf_null_reward_and_int_q(client, server, model):
    body = (b'\n{"src": 0, "action": 0, "dst": 1, "q": 2, "reward": null}\r\n\r\n   \n'
            b'{"src":1,"action":0,"dst":2,"q":-0.0,"reward":3,"visits":0}')  # no final newline
    assert post_edges(client.http, model, body).json()["accepted"] == 2
    rows = stored_edges(server.database_url, model)
    assert rows == [(0, 0, 1, 2.0, None, 0), (1, 0, 2, 0.0, 3.0, 0)]
    # q and reward are stored as floats even when sent as JSON integers
    typeof = "typeof(q)" if is_sqlite(server.database_url) else "pg_typeof(q)::text"
    types = query(server.database_url,
                  f"SELECT DISTINCT {typeof} FROM edges WHERE model_id = ?", (model,))
    assert types == [("real",) if is_sqlite(server.database_url) else ("double precision",)]


def test_empty_body_accepts_nothing(client, server, model):
    before = stored_counts(server.database_url)
    for body in (b"", b"\n\n  \n"):
        assert post_edges(client.http, model, body).json() == {"model": model, "accepted": 0}
    assert stored_counts(server.database_url) == before
    assert client.get_model(model)["revision"] == 0  # nothing changed: no cached graph goes


@pytest.mark.parametrize("content_type", [f"{NDJSON}; charset=utf-8", "Application/X-NDJSON"])
def test_content_type_parameters_and_case(client, model, content_type):
    response = post_edges(client.http, model, ndjson(GOOD), content_type=content_type)
    assert response.status_code == 200, response.text


def chain_body(n: int, bad: dict[int, bytes] | None = None) -> bytes:
    """``n`` lines ``s -> s+1`` on a chain env; ``bad`` replaces lines (1-based) by raw bytes."""
    bad = bad or {}
    return b"".join(
        bad.get(i + 1, b'{"src":%d,"action":0,"dst":%d,"q":%d.5,"reward":1.0,"visits":1}' % (
            i, i + 1, i)) + b"\n"
        for i in range(n)
    )


BIG = 25_000
"""More lines than the server's default batch (20 000): one request, two batches."""


def test_big_body_spans_batches(client, server, new_name):
    model = new_model(client.http, new_name("big"), n_states=BIG + 1, n_actions=1)
    response = post_edges(client.http, model, chain_body(BIG))
    assert response.status_code == 200, response.text
    assert response.json()["accepted"] == BIG
    assert client.get_model(model)["n_edges"] == BIG
    rows = stored_edges(server.database_url, model)
    assert rows[0] == (0, 0, 1, 0.5, 1.0, 1) and rows[-1] == (BIG - 1, 0, BIG, BIG - 0.5, 1.0, 1)


@pytest.mark.parametrize("line", [12_345, 20_000, 20_001, BIG])
def test_bad_line_deep_in_a_big_body_stores_nothing(client, server, new_name, line):
    model = new_model(client.http, new_name("big"), n_states=BIG + 1, n_actions=1)
    before = stored_counts(server.database_url)
    body = chain_body(BIG, {line: b'{"src": 5, "action": 0, "dst": 6, "q": 1.0'})
    problem = assert_problem(post_edges(client.http, model, body), 422, line=line)
    assert problem["detail"].startswith(f"line {line}:")
    assert "JSON" in problem["detail"]
    assert stored_counts(server.database_url) == before
    assert client.get_model(model)["revision"] == 0


# -- every bad input -------------------------------------------------------------------------

E = b'{"src":3,"action":1,"dst":4,"q":1.0}'
"""A good fourth line, for the bad lines to differ from."""

BAD_LINES = {
    "truncated-json": (b'{"src":3,"action":1,"dst":4,', None),
    "not-json": (b"hello", None),
    "single-quotes": (b"{'src':3,'action':1,'dst':4,'q':1.0}", None),
    "trailing-comma": (b'{"src":3,"action":1,"dst":4,"q":1.0,}', None),
    "two-objects-on-a-line": (E + b" " + E, None),
    "two-objects-comma": (E + b"," + E, None),
    "array": (b"[3, 1, 4, 1.0]", None),
    "number": (b"42", None),
    "null": (b"null", None),
    "string": (b'"edge"', None),
    "invalid-utf8": (b'{"src":3,"action":1,"dst":4,"q":1.0,"\xff":1}', None),
    "nan-q": (b'{"src":3,"action":1,"dst":4,"q":NaN}', "q"),
    "infinity-q": (b'{"src":3,"action":1,"dst":4,"q":Infinity}', "q"),
    "minus-infinity-q": (b'{"src":3,"action":1,"dst":4,"q":-Infinity}', "q"),
    "overflowing-q": (b'{"src":3,"action":1,"dst":4,"q":1e400}', "q"),
    "huge-int-q": (b'{"src":3,"action":1,"dst":4,"q":1%s}' % (b"0" * 400), "q"),
    "nan-reward": (b'{"src":3,"action":1,"dst":4,"q":1.0,"reward":NaN}', "reward"),
    "infinity-reward": (b'{"src":3,"action":1,"dst":4,"q":1.0,"reward":Infinity}', "reward"),
    "string-q": (b'{"src":3,"action":1,"dst":4,"q":"1.0"}', "q"),
    "null-q": (b'{"src":3,"action":1,"dst":4,"q":null}', "q"),
    "bool-q": (b'{"src":3,"action":1,"dst":4,"q":true}', "q"),
    "string-reward": (b'{"src":3,"action":1,"dst":4,"q":1.0,"reward":"1"}', "reward"),
    "src-too-big": (b'{"src":10,"action":1,"dst":4,"q":1.0}', "src"),
    "src-negative": (b'{"src":-1,"action":1,"dst":4,"q":1.0}', "src"),
    "dst-too-big": (b'{"src":3,"action":1,"dst":10,"q":1.0}', "dst"),
    "dst-huge": (b'{"src":3,"action":1,"dst":%d,"q":1.0}' % 2**70, "dst"),
    "action-too-big": (b'{"src":3,"action":3,"dst":4,"q":1.0}', "action"),
    "action-negative": (b'{"src":3,"action":-1,"dst":4,"q":1.0}', "action"),
    "string-src": (b'{"src":"3","action":1,"dst":4,"q":1.0}', "src"),
    "float-action": (b'{"src":3,"action":1.0,"dst":4,"q":1.0}', "action"),
    "bool-src": (b'{"src":true,"action":1,"dst":4,"q":1.0}', "src"),
    "null-dst": (b'{"src":3,"action":1,"dst":null,"q":1.0}', "dst"),
    "float-visits": (b'{"src":3,"action":1,"dst":4,"q":1.0,"visits":1.5}', "visits"),
    "bool-visits": (b'{"src":3,"action":1,"dst":4,"q":1.0,"visits":false}', "visits"),
    "negative-visits": (b'{"src":3,"action":1,"dst":4,"q":1.0,"visits":-1}', "visits"),
    "huge-visits": (b'{"src":3,"action":1,"dst":4,"q":1.0,"visits":%d}' % 2**64, "visits"),
    "missing-src": (b'{"action":1,"dst":4,"q":1.0}', "src"),
    "missing-action": (b'{"src":3,"dst":4,"q":1.0}', "action"),
    "missing-dst": (b'{"src":3,"action":1,"q":1.0}', "dst"),
    "missing-q": (b'{"src":3,"action":1,"dst":4}', "q"),
    "unknown-field": (b'{"src":3,"action":1,"dst":4,"q":1.0,"model":7}', "model"),
    "empty-object": (b"{}", "src"),
}


@pytest.mark.parametrize(("bad", "field"), list(BAD_LINES.values()), ids=list(BAD_LINES))
def test_bad_line_is_422_naming_it_and_stores_nothing(client, server, model, bad, field):
    post_edges(client.http, model, ndjson(GOOD[:1]))  # something stored already
    before = stored_counts(server.database_url)
    rows = stored_edges(server.database_url, model)
    revision = client.get_model(model)["revision"]
    body = ndjson(GOOD) + bad + b"\n" + ndjson([edge(5, 0, 6, 1.0)])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=4)
    assert problem["detail"].startswith("line 4: ")
    if field is not None:
        assert problem["field"] == field
        assert field in problem["detail"]
    assert stored_counts(server.database_url) == before
    assert stored_edges(server.database_url, model) == rows
    assert client.get_model(model)["revision"] == revision


JOINED_ONLY = {
    # an object split over lines 1-2, two objects on line 3
    "split-object": (b'{"src":0,"action":0,"dst":1\n'
                     b'"q":1.0}\n'
                     b'{"src":1,"action":0,"dst":2,"q":1.0},{"src":2,"action":0,"dst":3,"q":1.0}\n'),
    # a string (then overridden by a duplicate key) swallows the end of line 1
    "brace-in-string": (b'{"src":0,"action":0,"dst":1,"q":"}\n'
                        b'{","q":1.0}\n'
                        b'{"src":1,"action":0,"dst":2,"q":1.0}\n'),
}


@pytest.mark.parametrize("body", list(JOINED_ONLY.values()), ids=list(JOINED_ONLY))
def test_lines_valid_only_when_joined_are_malformed(client, server, model, body):
    """Each line on its own is bad, though the lines joined by commas decode to good edges."""
    before = stored_counts(server.database_url)
    problem = assert_problem(post_edges(client.http, model, body), 422, line=1)
    assert "JSON" in problem["detail"]
    assert stored_counts(server.database_url) == before


def test_overlong_line_is_refused(client, server, model):
    """A valid but absurdly long line, and a line that never ends, are refused by number."""
    before = stored_counts(server.database_url)
    long_q = b'{"src":3,"action":1,"dst":4,"q":1.%s}\n' % (b"0" * 70_000)
    problem = assert_problem(post_edges(client.http, model, ndjson(GOOD[:2]) + long_q), 422,
                             line=3)
    assert "longer than" in problem["detail"]

    def endless() -> Iterator[bytes]:
        yield ndjson(GOOD[:1]) + b'{"src":3,"action":1,"dst":4,"q":1.0,"pad":"'
        for _ in range(64):
            yield b"x" * 32_768

    assert_problem(post_edges(client.http, model, endless()), 422, line=2)
    assert stored_counts(server.database_url) == before


def test_line_numbers_count_blank_lines(client, server, model):
    before = stored_counts(server.database_url)
    body = ndjson(GOOD[:1]) + b"\n\r\n" + ndjson(GOOD[1:2]) + b"\n" + b'{"src": 1'
    assert_problem(post_edges(client.http, model, body), 422, line=6)
    assert stored_counts(server.database_url) == before


def test_duplicate_keys_follow_json_last_wins(client, server, model):
    """Not an error (JSON allows it; the last value counts), and never a server error."""
    body = (b'{"src":0,"action":0,"dst":1,"q":"x","q":2.0}\n'
            b'{"src":1,"action":0,"dst":2,"q":1.0,"q":"x"}\n')
    assert_problem(post_edges(client.http, model, body), 422, line=2, field="q")
    body = b'{"src":0,"action":0,"dst":1,"q":"x","q":2.0}\n'
    assert post_edges(client.http, model, body).json()["accepted"] == 1
    assert stored_edges(server.database_url, model) == [(0, 0, 1, 2.0, None, 0)]


def test_contradicting_dst_within_a_request(client, server, model):
    before = stored_counts(server.database_url)
    body = ndjson([edge(0, 0, 1, 1.0), edge(1, 0, 2, 1.0), edge(0, 1, 5, 1.0),
                   edge(0, 0, 2, 1.0), edge(4, 0, 5, 1.0)])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=4, field="dst")
    assert "contradicts" in problem["detail"]
    assert stored_counts(server.database_url) == before


def test_contradicting_dst_against_a_stored_edge(client, server, model):
    post_edges(client.http, model, ndjson(GOOD))
    before = stored_counts(server.database_url)
    rows = stored_edges(server.database_url, model)
    body = ndjson([edge(3, 0, 4, 1.0), edge(0, 0, 1, 9.0), edge(1, 1, 3, 1.0)])
    problem = assert_problem(post_edges(client.http, model, body), 422, line=3, field="dst")
    assert "(src 1, action 1) -> 2" in problem["detail"]
    assert stored_counts(server.database_url) == before
    assert stored_edges(server.database_url, model) == rows  # the q of line 2 not applied


def test_contradiction_is_per_model(client, server, new_name):
    """Another model of the same env may store anything for the same (src, action)."""
    env = new_name("env")
    first = new_model(client.http, env)
    second = client.http.post(f"/envs/{env}/models",
                              json={"task": "u", "algorithm": "external", "gamma": 0.5})
    post_edges(client.http, first, ndjson([edge(0, 0, 1, 1.0)]))
    other = second.json()["id"]
    assert post_edges(client.http, other, ndjson([edge(0, 0, 2, 1.0)])).status_code == 200


def test_sealed_model_is_409(client, server, model):
    post_edges(client.http, model, ndjson(GOOD))
    client.seal(model)
    before = stored_counts(server.database_url)
    rows = stored_edges(server.database_url, model)
    problem = assert_problem(post_edges(client.http, model, ndjson([edge(0, 0, 1, 99.0)])), 409,
                             model=model)
    assert "sealed" in problem["detail"]
    assert stored_counts(server.database_url) == before
    assert stored_edges(server.database_url, model) == rows


def test_unknown_model_is_404(client, server):
    before = stored_counts(server.database_url)
    problem = assert_problem(post_edges(client.http, 987_654, ndjson(GOOD)), 404, model=987_654)
    assert "987654" in problem["detail"]
    assert stored_counts(server.database_url) == before


@pytest.mark.parametrize("content_type", ["application/json", "text/plain", ""])
def test_wrong_content_type_is_415(client, server, model, content_type):
    before = stored_counts(server.database_url)
    problem = assert_problem(post_edges(client.http, model, ndjson(GOOD), content_type), 415)
    assert NDJSON in problem["detail"]
    assert stored_counts(server.database_url) == before


# -- many batches in one request: a server with a tiny batch ---------------------------------


@pytest.fixture(scope="module")
def small_batch_server(databases) -> Iterator[Server]:
    url = databases.new("small-batch")
    with running_server(url, env={"QSTORE_INGEST_BATCH_LINES": str(SMALL_BATCH)}) as base:
        yield Server(base, url)


@pytest.fixture
def small(small_batch_server) -> Iterator[tuple[Server, httpx.Client]]:
    with httpx.Client(base_url=small_batch_server.base_url, timeout=30) as http:
        yield small_batch_server, http


def trickle(body: bytes, piece: int, pause: float = 0.01) -> Iterator[bytes]:
    """The body in pieces of ``piece`` bytes (cutting lines), each arriving on its own."""
    for i in range(0, len(body), piece):
        yield body[i:i + piece]
        time.sleep(pause)


LINES = 60
"""About nine batches of seven lines."""


def test_many_batches_one_request(small, new_name):
    srv, http = small
    model = new_model(http, new_name("trickle"), n_states=LINES + 1, n_actions=1)
    response = post_edges(http, model, trickle(chain_body(LINES), piece=150))
    assert response.status_code == 200, response.text
    assert response.json()["accepted"] == LINES
    rows = stored_edges(srv.database_url, model)
    assert [r[0] for r in rows] == list(range(LINES))


@pytest.mark.parametrize(
    ("bad", "field"),
    [(b'{"src": 3, "act', None),
     (b'{"src":3,"action":0,"dst":4,"q":NaN}', "q"),
     (b'{"src":0,"action":0,"dst":7,"q":1.0}', "dst")],  # contradicts line 1, batches back
    ids=["malformed", "nan", "contradiction"],
)
def test_bad_line_in_the_last_batch_stores_nothing_of_earlier_batches(small, new_name, bad,
                                                                      field):
    srv, http = small
    model = new_model(http, new_name("trickle"), n_states=LINES + 1, n_actions=1)
    before = stored_counts(srv.database_url)
    seen_mid_request: list[dict[str, int]] = []

    def body() -> Iterator[bytes]:
        pieces = list(trickle(chain_body(LINES, {LINES: bad}), piece=150, pause=0))
        for i, piece in enumerate(pieces):
            yield piece
            time.sleep(0.01)
            if i == len(pieces) // 2:  # several batches in: none is visible to a reader
                time.sleep(0.1)
                seen_mid_request.append(stored_counts(srv.database_url))

    problem = assert_problem(post_edges(http, model, body()), 422, line=LINES)
    if field is not None:
        assert problem["field"] == field
    assert seen_mid_request == [before]
    assert stored_counts(srv.database_url) == before
    assert http.get(f"/models/{model}").json()["revision"] == 0


# -- a body that ends early ------------------------------------------------------------------


def _raw_request(base_url: str, model: int, headers: str, body: bytes) -> None:
    """Send a request whose body ends early, then drop the connection."""
    address = urlsplit(base_url)
    with socket.create_connection((address.hostname, address.port), timeout=10) as sock:
        sock.sendall(
            f"POST /models/{model}/edges HTTP/1.1\r\nHost: {address.netloc}\r\n"
            f"Content-Type: {NDJSON}\r\n{headers}\r\n".encode()
        )
        for i in range(0, len(body), 200):  # in pieces, so that batches are written
            sock.sendall(body[i:i + 200])
            time.sleep(0.01)
        time.sleep(0.2)


def _chunked(body: bytes) -> bytes:
    return b"".join(b"%x\r\n%s\r\n" % (len(body[i:i + 100]), body[i:i + 100])
                    for i in range(0, len(body), 100))  # no final 0-length chunk


@pytest.mark.parametrize("framing", ["content-length", "chunked"])
@pytest.mark.parametrize("cut", ["after-a-line", "mid-line"])
def test_body_that_ends_early_stores_nothing(small, new_name, framing, cut):
    srv, http = small
    model = new_model(http, new_name("dropped"), n_states=LINES + 1, n_actions=1)
    before = stored_counts(srv.database_url)
    body = chain_body(40)
    if cut == "mid-line":
        body = body[:-10]
    if framing == "content-length":
        _raw_request(srv.base_url, model, f"Content-Length: {len(body) + 10_000}\r\n", body)
    else:
        _raw_request(srv.base_url, model, "Transfer-Encoding: chunked\r\n", _chunked(body))
    # Briefly, nothing shows up (a commit would come at once if it were coming at all)...
    assert not eventually(lambda: stored_counts(srv.database_url) != before, timeout=0.5)
    # ...and once the server has rolled the request back, a new one on the same model stores
    # its own edges only (it waits for the write lock the dropped request held).
    response = post_edges(http, model, ndjson([edge(50, 0, 51, 1.0)]))
    assert response.status_code == 200, response.text
    assert stored_edges(srv.database_url, model) == [(50, 0, 51, 1.0, None, 0)]
    assert http.get(f"/models/{model}").json()["revision"] == 1
    assert http.get("/ready").status_code == 200


def test_content_length_body_of_a_finished_request(small, new_name):
    """The raw-socket helper itself stores a complete body (so the early-end test means it)."""
    srv, http = small
    model = new_model(http, new_name("complete"), n_states=LINES + 1, n_actions=1)
    body = chain_body(40)
    _raw_request(srv.base_url, model, f"Content-Length: {len(body)}\r\n", body)
    assert eventually(lambda: len(stored_edges(srv.database_url, model)) == 40)


def test_ndjson_helper_round_trips():
    assert json.loads(ndjson([edge(1, 2, 3, 0.5)]).decode()) == edge(1, 2, 3, 0.5)


# -- a stalled upload ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def impatient_server(databases) -> Iterator[Server]:
    url = databases.new("impatient")
    env = {"QSTORE_INGEST_BATCH_LINES": str(SMALL_BATCH), "QSTORE_INGEST_IDLE_TIMEOUT": "1.5"}
    with running_server(url, env=env) as base:
        yield Server(base, url)


def test_a_stalled_upload_holds_up_no_other_write_and_times_out(impatient_server, new_name):
    srv = impatient_server
    with httpx.Client(base_url=srv.base_url, timeout=30) as http:
        model = new_model(http, new_name("stall"), n_states=LINES + 1, n_actions=1)
        other = new_model(http, new_name("other"), n_states=LINES + 1, n_actions=1)
        before = stored_counts(srv.database_url)
        address = urlsplit(srv.base_url)
        body = chain_body(30)
        with socket.create_connection((address.hostname, address.port), timeout=10) as sock:
            sock.sendall(
                f"POST /models/{model}/edges HTTP/1.1\r\nHost: {address.netloc}\r\n"
                f"Content-Type: {NDJSON}\r\nContent-Length: {len(body) + 500}\r\n\r\n".encode()
                + body
            )
            time.sleep(0.3)  # several batches staged; now the client goes quiet
            # every other write goes ahead while the upload hangs
            t0 = time.monotonic()
            assert post_edges(http, other, ndjson([edge(0, 0, 1, 1.0)])).status_code == 200
            assert http.post("/envs", json={"name": new_name("during"), "n_states": 2,
                                            "n_actions": 1}).status_code == 201
            assert time.monotonic() - t0 < 1.0
            sock.settimeout(10)
            reply = sock.recv(65536).decode()
        assert reply.startswith("HTTP/1.1 408"), reply[:200]
        assert "application/problem+json" in reply
        after = stored_counts(srv.database_url)
        assert after["edges"] == before["edges"] + 1  # only the other model's edge
        assert stored_edges(srv.database_url, model) == []
