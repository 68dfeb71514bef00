"""``n_edges`` of a listed model: a sealed model's is stored at its seal (migration 0010), so
``GET /models`` counts no edges for it; a training model's is counted live."""

from __future__ import annotations

from sqlalchemy import text

from app.service.store.db import make_engine
from tests.helpers import ndjson, post_edges, query, unique_name
from tests.service.api.store_helpers import new_model, register

LINES = [{"src": s, "action": 0, "dst": s + 1, "q": 0.0, "reward": 1.0} for s in range(3)]


def test_a_sealed_models_count_is_the_one_stored_at_its_seal(client, database_url):
    http = client.http
    env = unique_name("counted")
    register(http, env, n_states=4, n_actions=1, goals=[3])
    sealed, training = new_model(http, env, "a")["id"], new_model(http, env, "b")["id"]
    for model in (sealed, training):
        assert post_edges(http, model, ndjson(LINES)).status_code == 200
    assert http.post(f"/models/{sealed}/seal").json()["n_edges"] == 3
    assert query(database_url, "SELECT id, n_edges FROM models WHERE id IN (?, ?) ORDER BY id",
                 (sealed, training)) == [(sealed, 3), (training, None)]

    def listed() -> dict[int, int]:
        page = http.get("/models", params={"env": env}).json()["items"]
        return {m["id"]: m["n_edges"] for m in page}

    assert listed() == {sealed: 3, training: 3}
    # one edge removed behind the API's back: the listing reads the sealed model's stored
    # count (it counted nothing), and counts the training model's table
    engine = make_engine(database_url)
    try:
        with engine.begin() as con:
            con.execute(text("DELETE FROM edges WHERE model_id IN (:a, :b) AND src = 2"),
                        {"a": sealed, "b": training})
    finally:
        engine.dispose()
    assert listed() == {sealed: 3, training: 2}
    assert http.get(f"/models/{training}").json()["n_edges"] == 2
