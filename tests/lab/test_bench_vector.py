"""The bytes-per-edge measure of ``qstore bench vector`` on a small grid, both databases: one
k-component model stores its edges in less than k one-reward models of the same edges."""

from __future__ import annotations

from pathlib import Path

from app.envs.kinds.grid.model import make_grid
from app.sdk.client import Client
from app.sdk.worker import env_create
from qstore_lab import bench_vector
from tests.helpers import is_sqlite, sqlite_path
from tests.service.api.store_helpers import server_with


def test_one_vector_model_is_smaller_than_k_scalar_models(databases):
    with server_with(databases) as server, Client(server.base_url) as client:
        url = server.database_url
        if is_sqlite(url):
            def stored() -> int:
                return bench_vector._sqlite_bytes(Path(sqlite_path(url)))
        else:
            def stored() -> int:
                return bench_vector._postgres_bytes(url)
        mdp = make_grid(16)
        client.ensure_env(env_create(mdp))
        # empty tables: a few pages (on PostgreSQL, each index's first pages in each partition)
        assert stored() < 400_000
        for k in (2, 6):
            row = bench_vector.measure(client, mdp.name, 16, k, "float", stored)
            assert row["edges"] == 2 * 16 * 15
            assert 8 * k < row["vector_bytes_per_edge"] < row["scalar_models_bytes_per_edge"]
        assert row["vector_vs_scalar_models"] < 0.5  # k = 6
        # the models were dropped again: nothing is left but empty pages
        assert client.http.get("/models", params={"env": mdp.name}).json()["items"] == []
