"""``PUT /models/{id}/qtable``: dense Q-tables as .npy, .npz or JSON, stored as edges; every
bad table refused whole; a bare table of a converged model composes like stored rewards."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers import assert_problem, stored_counts, stored_edges
from tests.service.api.store_helpers import (
    grid,
    new_model,
    npy,
    npz,
    optimal_q,
    put_table,
    register,
)

# A 4-state, 2-action env that is not built in: 3 is the goal, action 1 of state 1 and both
# of state 3 are not available.
Q = [[1.0, 2.0], [3.0, 0.0], [4.0, 5.0], [0.0, 0.0]]
NEXT = [[1, 2], [3, -1], [3, 3], [-1, -1]]
REWARD = [[0.5, None], [1.0, 9.0], [None, 2.0], [7.0, 7.0]]
ROWS = [(0, 0, 1, 1.0), (0, 1, 2, 2.0), (1, 0, 3, 3.0), (2, 0, 3, 4.0), (2, 1, 3, 5.0)]


@pytest.fixture
def env(client, new_name) -> str:
    name = new_name("qt")
    register(client.http, name, 4, 2, [3])
    return name


@pytest.fixture
def model(client, env) -> int:
    return int(new_model(client.http, env)["id"])


def test_json_table_is_stored_as_edges(client, server, model):
    response = put_table(client.http, model, {"q": Q, "next_state": NEXT, "reward": REWARD})
    assert response.status_code == 200, response.text
    out = response.json()
    assert (out["id"], out["n_edges"], out["status"], out["revision"]) == (model, 5, "training", 1)
    assert stored_edges(server.database_url, model) == [
        (0, 0, 1, 1.0, 0.5, 0), (0, 1, 2, 2.0, None, 0), (1, 0, 3, 3.0, 1.0, 0),
        (2, 0, 3, 4.0, None, 0), (2, 1, 3, 5.0, 2.0, 0),
    ]


def test_json_table_without_rewards_stores_null_rewards(client, server, model):
    assert put_table(client.http, model, {"q": Q, "next_state": NEXT}).status_code == 200
    assert stored_edges(server.database_url, model) == [(*r, None, 0) for r in ROWS]


def test_npz_table_with_rewards(client, server, model):
    reward = np.array([[np.nan if r is None else r for r in row] for row in REWARD])
    body = npz(compressed=True, q=np.array(Q), next_state=np.array(NEXT), reward=reward)
    assert put_table(client.http, model, body, "application/x-npz").status_code == 200
    stored = stored_edges(server.database_url, model)
    assert [(s, a, d, q) for s, a, d, q, _, _ in stored] == ROWS
    assert [r for *_, r, _ in stored] == [0.5, None, 1.0, None, 2.0]


def test_an_upload_replaces_the_edges(client, server, model):
    assert put_table(client.http, model, {"q": Q, "next_state": NEXT}).status_code == 200
    fewer = [[-1, -1], [3, -1], [-1, -1], [-1, -1]]
    response = put_table(client.http, model, {"q": Q, "next_state": fewer})
    assert response.status_code == 200
    assert response.json()["n_edges"] == 1 and response.json()["revision"] == 2
    assert stored_edges(server.database_url, model) == [(1, 0, 3, 3.0, None, 0)]


def test_seal_in_the_same_request_then_a_sealed_model_is_409(client, server, model):
    response = put_table(client.http, model, {"q": Q, "next_state": NEXT}, seal="true")
    assert response.status_code == 200
    assert response.json()["status"] == "ready" and response.json()["sealed_at"]
    before = stored_edges(server.database_url, model)
    again = put_table(client.http, model, {"q": [[0.0] * 2] * 4, "next_state": NEXT})
    body = assert_problem(again, 409, model=model)
    assert "sealed" in body["detail"]
    assert stored_edges(server.database_url, model) == before


def test_npy_on_a_built_in_grid_takes_the_env_transitions(client, server):
    mdp = grid(client.http, 4)
    model = new_model(client.http, mdp.name, "path", gamma=0.9)["id"]
    q = optimal_q(mdp, mdp.rewards["path"], 0.9)
    q[mdp.next_state < 0] = np.nan  # entries of unavailable actions are never read
    response = put_table(client.http, model, npy(q), "application/x-npy")
    assert response.status_code == 200, response.text
    valid = np.argwhere(mdp.next_state >= 0)
    stored = stored_edges(server.database_url, model)
    assert [(s, a, d) for s, a, d, *_ in stored] == [
        (int(s), int(a), int(mdp.next_state[s, a])) for s, a in valid]
    assert [e[3] for e in stored] == pytest.approx([q[s, a] for s, a in valid])


def test_json_without_next_state_on_a_built_in_grid_takes_the_env_transitions(client, server):
    mdp = grid(client.http, 3)
    model = new_model(client.http, mdp.name, "path")["id"]
    q = np.where(mdp.next_state >= 0, 1.5, 0.0)
    response = put_table(client.http, model, {"q": q.tolist()})
    assert response.status_code == 200, response.text
    stored = stored_edges(server.database_url, model)
    assert [(s, a, d) for s, a, d, *_ in stored] == [
        (int(s), int(a), int(mdp.next_state[s, a])) for s, a in np.argwhere(mdp.next_state >= 0)]


def test_npy_needs_a_built_in_env(client, server, model):
    before = stored_counts(server.database_url)
    body = assert_problem(put_table(client.http, model, npy(np.array(Q))), 422,
                          field="next_state")
    assert "built in" in body["detail"]
    assert stored_counts(server.database_url) == before


def test_next_state_contradicting_a_built_in_env_is_422(client, server):
    mdp = grid(client.http, 3)
    model = new_model(client.http, mdp.name, "path")["id"]
    nxt = mdp.next_state.copy()
    nxt[0, 0] = 5
    q = np.zeros(nxt.shape)
    assert_problem(put_table(client.http, model, npz(q=q, next_state=nxt)), 422,
                   field="next_state", index=[0, 0])
    assert stored_edges(server.database_url, model) == []


GOOD = {"q": Q, "next_state": NEXT}


@pytest.mark.parametrize(
    ("change", "field", "index"),
    [
        ({"q": Q[:3]}, "q", None),
        ({"q": [[1.0, 2.0], [3.0], [4.0, 5.0], [0.0, 0.0]]}, "q", None),
        ({"q": [[1.0, 2.0], [3.0, "x"], [4.0, 5.0], [0.0, 0.0]]}, "q", [1, 1]),
        ({"q": [[1.0, True], [3.0, 0], [4.0, 5.0], [0.0, 0.0]]}, "q", [0, 1]),
        ({"q": [[1.0, 2.0], [None, 0], [4.0, 5.0], [0.0, 0.0]]}, "q", [1, 0]),
        ({"q": [[1.0, 2.0], [10**400, 0], [4.0, 5.0], [0.0, 0.0]]}, "q", None),
        ({"q": "table"}, "q", None),
        ({"next_state": [[1, 2], [3, -1], [4, 3], [-1, -1]]}, "next_state", [2, 0]),
        ({"next_state": [[1, 2], [3, -2], [3, 3], [-1, -1]]}, "next_state", [1, 1]),
        ({"next_state": [[1, 2.0], [3, -1], [3, 3], [-1, -1]]}, "next_state", [0, 1]),
        ({"next_state": [[1, 2], [3, 2**70], [3, 3], [-1, -1]]}, "next_state", None),
        ({"next_state": None}, "next_state", None),
        ({"reward": [[1.0, "2"], [0, 0], [0, 0], [0, 0]]}, "reward", [0, 1]),
        ({"reward": [[1.0], [0, 0], [0, 0], [0, 0]]}, "reward", None),
        ({"visits": [[1, 1]] * 4}, "visits", None),
    ],
)
def test_a_bad_json_table_is_422_and_stores_nothing(client, server, model, change, field, index):
    assert put_table(client.http, model, {**GOOD, "reward": REWARD}).status_code == 200
    before = stored_edges(server.database_url, model)
    table = {k: v for k, v in {**GOOD, **change}.items() if v is not None}
    problem = assert_problem(put_table(client.http, model, table), 422, field=field)
    if index is not None:
        assert problem["index"] == index
    assert stored_edges(server.database_url, model) == before
    assert client.get_model(model)["revision"] == 1


@pytest.mark.parametrize(
    "body",
    [b"[1, 2]", b"{not json", b'"q"', b"{}"],
)
def test_a_body_that_is_not_a_table_object_is_422(client, server, model, body):
    before = stored_counts(server.database_url)
    assert_problem(put_table(client.http, model, body, "application/json"), 422)
    assert stored_counts(server.database_url) == before


def _object_npy() -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.array([[object(), 1]] * 4, dtype=object), allow_pickle=True)
    return buf.getvalue()


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (npz(q=np.zeros((4, 3)), next_state=np.array(NEXT)), "q"),
        (npz(q=np.zeros((4, 2), dtype=complex), next_state=np.array(NEXT)), "q"),
        (npz(q=np.zeros((4, 2)), next_state=np.array(NEXT, dtype=float)), "next_state"),
        (npz(q=np.zeros((4, 2)), next_state=np.array(NEXT), visits=np.ones((4, 2))), "visits"),
        (npz(next_state=np.array(NEXT)), "q"),
        (npz(q=np.where(np.array(NEXT) == 2, np.inf, 0.0), next_state=np.array(NEXT)), "q"),
        (npz(q=np.zeros((4, 2)), next_state=np.array(NEXT),
             reward=np.full((4, 2), -np.inf)), "reward"),
        (_object_npy(), "q"),
        (b"\x93NUMPY garbage", "q"),
        (b"PK\x03\x04 not really a zip", None),
        (b"hello", None),
    ],
)
def test_a_bad_numpy_table_is_422_and_stores_nothing(client, server, model, body, field):
    before = stored_counts(server.database_url)
    problem = assert_problem(put_table(client.http, model, body), 422)
    assert problem.get("field") == field
    assert stored_counts(server.database_url) == before


def test_media_type_and_unknown_model(client, server, model):
    before = stored_counts(server.database_url)
    assert_problem(put_table(client.http, model, b"q", "text/plain"), 415)
    assert_problem(put_table(client.http, 987654, GOOD), 404, model=987654)
    assert_problem(client.http.put("/models/0/qtable", json=GOOD), 422)
    assert stored_counts(server.database_url) == before


# -- a bare Q-table composes as its rewards would ----------------------------------------------


def _compose(client, env, models, **extra):
    response = client.http.post("/compose", json={
        "env": env, "terms": [{"model": m, "weight": 1.0} for m in models], **extra})
    assert response.status_code == 200, response.text
    return response.json()


@pytest.mark.parametrize("gamma", [0.5, 0.99])
def test_a_bare_converged_q_table_composes_like_stored_rewards(client, gamma):
    size = 5
    mdp = grid(client.http, size)
    bare, stored = [], []
    for task in ("path", "gold"):
        q = optimal_q(mdp, mdp.rewards[task], gamma)
        b = new_model(client.http, mdp.name, task, gamma=gamma)["id"]
        assert put_table(client.http, b, npy(q), seal="true").status_code == 200
        s = new_model(client.http, mdp.name, task, gamma=gamma)["id"]
        body = npz(q=q, next_state=mdp.next_state, reward=mdp.rewards[task])
        assert put_table(client.http, s, body, seal="true").status_code == 200
        bare.append(b)
        stored.append(s)
    from_bare = _compose(client, mdp.name, bare)
    from_stored = _compose(client, mdp.name, stored)
    optimum = 3 * size + 195
    assert from_stored["return"] == optimum
    assert from_bare["return"] == pytest.approx(optimum, abs=1e-9)
    assert from_bare["reached_goal"]
    # the rewards were recovered, the response says so; with none stored it cannot tell the
    # residual
    assert from_bare["stats"]["rewards_recovered"] == [True, True]
    assert from_bare["stats"]["max_residual"] == [None, None]
    assert "recovered" in from_bare["guarantee"]
    assert from_stored["stats"]["rewards_recovered"] == [False, False]
    assert "recovered" not in from_stored["guarantee"]
    # every step's recovered reward is the true one
    true_step = {(p["state"], p["action"]): p["reward"] for p in from_stored["path"]}
    for step in from_bare["path"]:
        s, a = step["state"], step["action"]
        expected = mdp.rewards["path"][s, a] + mdp.rewards["gold"][s, a]
        assert step["reward"] == pytest.approx(expected, abs=1e-9)
    if gamma == 0.5:
        # dyadic γ: recovery is exact in binary, so even the ties break alike
        assert [(p["state"], p["action"]) for p in from_bare["path"]] == list(true_step)


def test_partly_stored_rewards_report_the_residual(client):
    mdp = grid(client.http, 4)
    q = optimal_q(mdp, mdp.rewards["path"], 0.9)
    reward = mdp.rewards["path"].copy()
    reward[::2] = np.nan  # half of them unknown
    reward[1, 0] += 0.25  # and one stored reward 0.25 off what q says
    model = new_model(client.http, mdp.name, "path", gamma=0.9)["id"]
    body = {"q": q.tolist(), "reward": [[None if r != r else r for r in row]
                                        for row in reward.tolist()]}
    assert put_table(client.http, model, body, seal="true").status_code == 200
    result = _compose(client, mdp.name, [model])
    assert result["stats"]["rewards_recovered"] == [True]
    assert result["stats"]["max_residual"][0] == pytest.approx(0.25)
