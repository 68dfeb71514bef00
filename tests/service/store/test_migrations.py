"""Each migration on a store that has data: built at the revision before, rows inserted, then
upgraded (the data carried over, the new schema in force) and downgraded again."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from alembic import command
from sqlalchemy import Connection, Engine, inspect, text
from sqlalchemy.exc import IntegrityError

from app.service.store import snapshots
from app.service.store.db import alembic_config, make_engine
from tests.databases import Databases

EDGE_ROWS = "SELECT model_id, src, action, dst, q, reward, visits FROM edges"
TWO_EDGES = ("INSERT INTO edges (model_id, src, action, dst, q, visits)"
             " VALUES (:m, 0, 0, 1, 1.5, 2), (:m, 1, 0, 2, 0.5, 1)")
"""A model's two edges ``0 -> 1 -> 2`` (bind ``m``)."""


@contextmanager
def store_at(databases: Databases, label: str, revision: str) -> Iterator[tuple[str, Engine]]:
    """A fresh database migrated up to ``revision``: its URL and an engine on it (disposed at
    the end)."""
    url = databases.new(label)
    command.upgrade(alembic_config(url), revision)
    engine = make_engine(url)
    try:
        yield url, engine
    finally:
        engine.dispose()


def migrate(url: str, engine: Engine, revision: str, down: bool = False) -> None:
    """Up (or ``down``) to ``revision``, the engine's pooled connections closed first."""
    engine.dispose()
    (command.downgrade if down else command.upgrade)(alembic_config(url), revision)


def version(con: Connection) -> str:
    return str(con.execute(text("SELECT version_num FROM alembic_version")).scalar_one())


def add_env(con: Connection, n_states: int = 3, n_actions: int = 1) -> int:
    """The env ``e`` (start 0, its last state the goal, horizon 5); its id."""
    con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, horizon)"
                     " VALUES ('e', :n, :a, 0, :g, 5)"),
                {"n": n_states, "a": n_actions, "g": f"[{n_states - 1}]"})
    return int(con.execute(text("SELECT id FROM envs")).scalar_one())


def add_envs(con: Connection, kinds: dict[str, str | None]) -> None:
    """An env of each name, of its kind (``None``: none), shaped as :func:`add_env`'s."""
    for name, kind in kinds.items():
        con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                         "horizon, kind) VALUES (:n, 3, 1, 0, '[2]', 5, :k)"),
                    {"n": name, "k": kind})


def add_models(con: Connection, env_id: int, versions: tuple[int, ...] = (1, 2),
               revision: int = 1) -> list[int]:
    """Ready models of task ``t`` of the env, one per version; every model's id, in order."""
    for v in versions:
        con.execute(text(
            "INSERT INTO models (env_id, task, algorithm, gamma, version, status, revision)"
            " VALUES (:e, 't', 'external', 0.5, :v, 'ready', :r)"),
            {"e": env_id, "v": v, "r": revision})
    return list(con.execute(text("SELECT id FROM models ORDER BY id")).scalars().all())


def edge_rows(con: Connection, select: str = EDGE_ROWS) -> list[tuple]:
    return [tuple(r) for r in con.execute(text(select + " ORDER BY model_id, src, action")).all()]


def count(con: Connection, table: str) -> int:
    return int(con.execute(text(f"SELECT count(*) FROM {table}")).scalar_one())


MODEL_DST = ("ix_edges_model_dst", ["model_id", "dst"])
"""``edges``' second index before 0009."""


def assert_edges_table(engine: Engine, key: list[str],
                       second: tuple[str, list[str]] = MODEL_DST) -> None:
    """``edges`` keyed by ``key``, with both its indexes, and on SQLite still a WITHOUT ROWID
    table whose rows go with their model (SQLite rebuilds the table to change it)."""
    insp = inspect(engine)
    assert insp.get_pk_constraint("edges")["constrained_columns"] == key
    assert {i["name"]: i["column_names"] for i in insp.get_indexes("edges")} == {
        "ix_edges_src_dst_model": ["src", "dst", "model_id"], second[0]: second[1]}
    if engine.dialect.name == "sqlite":
        with engine.connect() as con:
            sql = con.execute(text("SELECT sql FROM sqlite_master WHERE name = 'edges'")
                              ).scalar_one()
        assert "WITHOUT ROWID" in sql.upper() and "ON DELETE CASCADE" in sql.upper()


def test_0002_keeps_the_data_and_ids_are_never_reused(databases):
    with store_at(databases, "migrate", "0001") as (url, engine):
        with engine.begin() as con:
            env_id = add_env(con)
            ids = add_models(con, env_id)
            for model_id in ids:
                con.execute(text(TWO_EDGES), {"m": model_id})
        migrate(url, engine, "0002")
        with engine.begin() as con:
            assert count(con, "edges") == 4
            assert con.execute(text("SELECT id FROM models ORDER BY id")).scalars().all() == ids
            assert version(con) == "0002"
            # delete the newest model: its edges go with it, and its id is never handed out
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": ids[-1]})
            assert count(con, "edges") == 2
            con.execute(text(
                "INSERT INTO models (env_id, task, algorithm, gamma, version, status, revision)"
                " VALUES (:e, 't', 'external', 0.5, 2, 'training', 0)"), {"e": env_id})
            newest = con.execute(text("SELECT max(id) FROM models")).scalar_one()
            assert newest > ids[-1]
        insp = inspect(engine)
        assert {c["name"] for c in insp.get_columns("aliases")} == {
            "env_id", "task", "alias", "model_id", "updated_at"}
        assert insp.get_pk_constraint("aliases")["constrained_columns"] == [
            "env_id", "task", "alias"]
        assert {i["name"] for i in insp.get_indexes("models")} >= {"ix_models_env_id"}
        assert [u["column_names"] for u in insp.get_unique_constraints("models")] == [
            ["env_id", "task", "version"]]
        migrate(url, engine, "0001", down=True)
        assert "aliases" not in inspect(engine).get_table_names()


def test_0003_keeps_the_data_and_takes_vector_and_q_less_edges(databases):
    with store_at(databases, "migrate3", "0002") as (url, engine):
        with engine.begin() as con:
            ids = add_models(con, add_env(con, n_actions=2))
            for model_id in ids:
                con.execute(text(
                    "INSERT INTO edges (model_id, src, action, dst, q, reward, visits) VALUES"
                    " (:m, 0, 0, 1, 1.5, 0.25, 2), (:m, 0, 1, 2, -3.0, NULL, 0),"
                    " (:m, 1, 0, 2, 0.5, 1.0, 1)"), {"m": model_id})
            before = edge_rows(con)
        migrate(url, engine, "0003")
        with engine.begin() as con:
            assert version(con) == "0003"
            assert edge_rows(con) == before
            assert con.execute(text("SELECT count(*) FROM edges WHERE rewards IS NOT NULL"
                                    " OR q IS NULL")).scalar_one() == 0
            assert con.execute(text("SELECT count(*) FROM models WHERE components IS NOT NULL")
                               ).scalar_one() == 0
            # a vector model, and an edge without q, now fit
            con.execute(text("UPDATE models SET components = :c WHERE id = :m"),
                        {"c": '["a", "b"]', "m": ids[1]})
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, rewards, visits)"
                             " VALUES (:m, 1, 1, 0, NULL, :r, 1)"),
                        {"m": ids[1], "r": struct.pack("<2d", 1.0, 2.0)})
            # the key, the indexes and the cascade survived the table's copy on SQLite
            with pytest.raises(IntegrityError), con.begin_nested():
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (:m, 0, 0, 2, 1.0, 1)"), {"m": ids[0]})
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": ids[0]})
            assert count(con, "edges") == 4
        assert_edges_table(engine, ["model_id", "src", "action"])
        columns = {c["name"]: c for c in inspect(engine).get_columns("edges")}
        assert columns["q"]["nullable"] and columns["rewards"]["nullable"]
        # down again: what the old schema cannot hold goes, the rest stays
        migrate(url, engine, "0002", down=True)
        with engine.begin() as con:
            assert edge_rows(con) == [r for r in before if r[0] == ids[1]]
        assert "rewards" not in {c["name"] for c in inspect(engine).get_columns("edges")}


def test_0004_adds_snapshots_that_a_sealed_model_of_before_gets_and_loses_with_it(databases):
    with store_at(databases, "migrate4", "0003") as (url, engine):
        with engine.begin() as con:
            [model_id] = add_models(con, add_env(con), versions=(1,), revision=4)
            con.execute(text(TWO_EDGES), {"m": model_id})
        migrate(url, engine, "0004")
        with engine.begin() as con:
            assert version(con) == "0004"
            assert count(con, "edges") == 2
            assert count(con, "snapshots") == 0
        migrate(url, engine, "head")  # the code that writes it reads today's
        assert snapshots.store(engine, model_id)
        with engine.begin() as con:
            assert con.execute(text("SELECT revision, n_edges FROM snapshots")).one() == (4, 2)
            assert count(con, "snapshot_chunks") == 1
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": model_id})
            assert count(con, "snapshots") == 0
            assert count(con, "snapshot_chunks") == 0
        migrate(url, engine, "0003", down=True)
        assert "snapshots" not in inspect(engine).get_table_names()


def test_0005_gives_built_in_envs_their_reward_names(databases):
    with store_at(databases, "migrate5", "0004") as (url, engine):
        with engine.begin() as con:
            add_envs(con, {"g": "grid", "q": "query", "h": None, "t": "test"})
        migrate(url, engine, "0005")
        with engine.begin() as con:
            rows = con.execute(text("SELECT name, reward_names FROM envs ORDER BY name")).all()
        names = {n: (json.loads(r) if isinstance(r, str) else r) for n, r in rows}
        assert names == {"g": ["path", "gold", "hazard", "step-cost"],
                         "q": ["closeness", "coverage"], "h": None, "t": None}
        migrate(url, engine, "0004", down=True)
        assert "reward_names" not in {c["name"] for c in inspect(engine).get_columns("envs")}


def test_0006_carries_every_env_over_as_deterministic(databases):
    with store_at(databases, "migrate6", "0005") as (url, engine):
        with engine.begin() as con:
            add_envs(con, {"g": "grid", "h": None})
        migrate(url, engine, "0006")
        with engine.begin() as con:
            assert con.execute(text("SELECT name, kind, n_states, dynamics FROM envs"
                                    " ORDER BY name")).all() == [
                ("g", "grid", 3, "deterministic"), ("h", None, 3, "deterministic")]
            # a row written without it (an older writer) gets the default; NULL is refused
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                             "horizon) VALUES ('i', 3, 1, 0, '[2]', 5)"))
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                             "horizon, dynamics) VALUES ('s', 3, 1, 0, '[2]', 5, 'stochastic')"))
            assert con.execute(text("SELECT name, dynamics FROM envs WHERE name IN ('i', 's')"
                                    " ORDER BY name")).all() == [
                ("i", "deterministic"), ("s", "stochastic")]
            with pytest.raises(IntegrityError), con.begin_nested():
                con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                                 "horizon, dynamics) VALUES ('n', 3, 1, 0, '[2]', 5, NULL)"))
        migrate(url, engine, "0005", down=True)
        assert "dynamics" not in {c["name"] for c in inspect(engine).get_columns("envs")}
        with engine.connect() as con:
            assert count(con, "envs") == 4


VECTOR_EDGE_ROWS = "SELECT model_id, src, action, dst, q, reward, rewards, visits FROM edges"


def test_0007_keys_edges_by_their_dst_and_carries_every_row_over(databases):
    packed = struct.pack("<2d", 1.0, -2.0)
    with store_at(databases, "migrate7", "0006") as (url, engine):
        with engine.begin() as con:
            scalar, vector = add_models(con, add_env(con, n_states=4, n_actions=2))
            con.execute(text("UPDATE models SET components = :c WHERE id = :m"),
                        {"c": '["a", "b"]', "m": vector})
            con.execute(text(
                "INSERT INTO edges (model_id, src, action, dst, q, reward, visits) VALUES"
                " (:m, 0, 0, 1, 1.5, 0.25, 2), (:m, 0, 1, 2, -3.0, NULL, 0),"
                " (:m, 1, 0, 3, NULL, 1.0, 7)"), {"m": scalar})
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, rewards, visits)"
                             " VALUES (:m, 0, 0, 2, :r, 4), (:m, 2, 1, 3, :r, 1)"),
                        {"m": vector, "r": packed})
            before = edge_rows(con, VECTOR_EDGE_ROWS)
        migrate(url, engine, "0007")
        with engine.begin() as con:
            assert version(con) == "0007"
            assert edge_rows(con, VECTOR_EDGE_ROWS) == before
            # a second successor of one (s, a) fits now; the same (s, a, s') twice does not
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
                             " VALUES (:m, 0, 0, 2, 1.5, 0.5, 3)"), {"m": scalar})
            with pytest.raises(IntegrityError), con.begin_nested():
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (:m, 0, 0, 1, 1.0, 1)"), {"m": scalar})
            with pytest.raises(IntegrityError), con.begin_nested():  # the foreign key stands
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (999, 0, 0, 1, 1.0, 1)"))
        assert_edges_table(engine, ["model_id", "src", "action", "dst"])
        columns = {c["name"]: c for c in inspect(engine).get_columns("edges")}
        assert columns["q"]["nullable"] and not columns["visits"]["nullable"]
        with engine.begin() as con:
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": vector})  # cascades
            assert count(con, "edges") == 4
        # down again: the (s, a) with two successors has no form in the old key and goes
        migrate(url, engine, "0006", down=True)
        with engine.begin() as con:
            assert edge_rows(con, VECTOR_EDGE_ROWS) == [
                r for r in before if r[0] == scalar and (r[1], r[2]) != (0, 0)]
        assert inspect(engine).get_pk_constraint("edges")["constrained_columns"] == [
            "model_id", "src", "action"]


def partitions(con: Connection) -> list[str]:
    """The partitions of ``edges`` on PostgreSQL, by name (none: a plain table)."""
    return list(con.execute(text(
        "SELECT c.relname FROM pg_inherits i JOIN pg_class c ON c.oid = i.inhrelid"
        " WHERE i.inhparent = 'edges'::regclass ORDER BY c.relname")).scalars())


def test_0008_hash_partitions_edges_on_postgresql_and_carries_every_row_over(databases):
    packed = struct.pack("<2d", 0.5, 4.0)
    with store_at(databases, "migrate8", "0007") as (url, engine):
        with engine.begin() as con:
            env = add_env(con, n_states=4, n_actions=2)
            scalar, vector = add_models(con, env)
            con.execute(text(TWO_EDGES), {"m": scalar})
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
                             " VALUES (:m, 0, 0, 2, NULL, -1.0, 3)"), {"m": scalar})
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, rewards, visits)"
                             " VALUES (:m, 0, 1, 3, :r, 4)"), {"m": vector, "r": packed})
            before = edge_rows(con, VECTOR_EDGE_ROWS)
        migrate(url, engine, "0008")
        postgres = engine.dialect.name == "postgresql"
        with engine.begin() as con:
            assert version(con) == "0008"
            assert edge_rows(con, VECTOR_EDGE_ROWS) == before
            if postgres:
                assert partitions(con) == [f"edges_p{i}" for i in range(8)]
            with pytest.raises(IntegrityError), con.begin_nested():  # the key holds
                con.execute(text(TWO_EDGES), {"m": scalar})
            with pytest.raises(IntegrityError), con.begin_nested():  # the foreign key stands
                con.execute(text(TWO_EDGES), {"m": 999})
        assert_edges_table(engine, ["model_id", "src", "action", "dst"])
        with engine.begin() as con:
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": vector})  # cascades
            assert edge_rows(con, VECTOR_EDGE_ROWS) == [r for r in before if r[0] == scalar]
            after_delete = edge_rows(con, VECTOR_EDGE_ROWS)
        migrate(url, engine, "0007", down=True)
        with engine.begin() as con:
            assert version(con) == "0007"
            assert edge_rows(con, VECTOR_EDGE_ROWS) == after_delete
            if postgres:
                assert partitions(con) == []
        assert_edges_table(engine, ["model_id", "src", "action", "dst"])


def test_0009_puts_dst_first_in_the_second_index_and_keeps_every_row(databases):
    key = ["model_id", "src", "action", "dst"]
    with store_at(databases, "migrate9", "0008") as (url, engine):
        with engine.begin() as con:
            env = add_env(con, n_states=4, n_actions=2)
            scalar, _ = add_models(con, env)
            con.execute(text(TWO_EDGES), {"m": scalar})
            before = edge_rows(con, VECTOR_EDGE_ROWS)
        migrate(url, engine, "0009")
        with engine.begin() as con:
            assert version(con) == "0009"
            assert edge_rows(con, VECTOR_EDGE_ROWS) == before
        assert_edges_table(engine, key, ("ix_edges_dst_model", ["dst", "model_id"]))
        migrate(url, engine, "0008", down=True)
        with engine.begin() as con:
            assert version(con) == "0008"
            assert edge_rows(con, VECTOR_EDGE_ROWS) == before
        assert_edges_table(engine, key)


def test_0010_counts_the_sealed_models_edges_once(databases):
    with store_at(databases, "migrate10", "0009") as (url, engine):
        with engine.begin() as con:
            env = add_env(con, n_states=4, n_actions=2)
            sealed, empty = add_models(con, env)
            con.execute(text(TWO_EDGES), {"m": sealed})
            con.execute(text("INSERT INTO models (env_id, task, algorithm, gamma, version, "
                             "status, revision) VALUES (:e, 'u', 'external', 0.5, 1, "
                             "'training', 0)"), {"e": env})
            training = int(con.execute(text("SELECT max(id) FROM models")).scalar_one())
            con.execute(text(TWO_EDGES), {"m": training})
            before = edge_rows(con)
        migrate(url, engine, "0010")
        with engine.begin() as con:
            assert version(con) == "0010"
            counts = dict(con.execute(text("SELECT id, n_edges FROM models")).all())
            assert counts == {sealed: 2, empty: 0, training: None}
            assert edge_rows(con) == before
        migrate(url, engine, "0009", down=True)
        with engine.begin() as con:
            assert version(con) == "0009"
            assert "n_edges" not in {c["name"] for c in inspect(con).get_columns("models")}
            assert edge_rows(con) == before
