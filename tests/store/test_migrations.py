"""Migration 0002 (aliases; model ids never reused on SQLite) on a store that has data."""

from __future__ import annotations

import json
import struct

import pytest
from alembic import command
from sqlalchemy import inspect, text
from sqlalchemy.exc import IntegrityError

from app.store import snapshots
from app.store.db import alembic_config, make_engine


def test_0002_keeps_the_data_and_ids_are_never_reused(databases):
    url = databases.new("migrate")
    command.upgrade(alembic_config(url), "0001")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, horizon)"
                             " VALUES ('e', 3, 1, 0, '[2]', 5)"))
            env_id = con.execute(text("SELECT id FROM envs")).scalar_one()
            for version in (1, 2):
                con.execute(text(
                    "INSERT INTO models (env_id, task, algorithm, gamma, version, status,"
                    " revision) VALUES (:e, 't', 'external', 0.5, :v, 'ready', 1)"),
                    {"e": env_id, "v": version})
            ids = con.execute(text("SELECT id FROM models ORDER BY id")).scalars().all()
            for model_id in ids:
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (:m, 0, 0, 1, 1.5, 2), (:m, 1, 0, 2, 0.5, 1)"),
                            {"m": model_id})
        engine.dispose()
        command.upgrade(alembic_config(url), "0002")
        with engine.begin() as con:
            assert con.execute(text("SELECT count(*) FROM edges")).scalar_one() == 4
            assert con.execute(text("SELECT id FROM models ORDER BY id")).scalars().all() == ids
            assert con.execute(text("SELECT version_num FROM alembic_version")).scalar_one() \
                == "0002"
            # delete the newest model: its edges go with it, and its id is never handed out
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": ids[-1]})
            assert con.execute(text("SELECT count(*) FROM edges")).scalar_one() == 2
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
        engine.dispose()
        command.downgrade(alembic_config(url), "0001")
        assert "aliases" not in inspect(engine).get_table_names()
    finally:
        engine.dispose()


def _seed_0002(url: str) -> list[tuple]:
    """A store at 0002 with two models' edges (one without reward); returns the edges."""
    command.upgrade(alembic_config(url), "0002")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, horizon)"
                             " VALUES ('e', 3, 2, 0, '[2]', 5)"))
            env_id = con.execute(text("SELECT id FROM envs")).scalar_one()
            for version in (1, 2):
                con.execute(text(
                    "INSERT INTO models (env_id, task, algorithm, gamma, version, status,"
                    " revision) VALUES (:e, 't', 'external', 0.5, :v, 'ready', 1)"),
                    {"e": env_id, "v": version})
            for model_id in con.execute(text("SELECT id FROM models")).scalars().all():
                con.execute(text(
                    "INSERT INTO edges (model_id, src, action, dst, q, reward, visits) VALUES"
                    " (:m, 0, 0, 1, 1.5, 0.25, 2), (:m, 0, 1, 2, -3.0, NULL, 0),"
                    " (:m, 1, 0, 2, 0.5, 1.0, 1)"), {"m": model_id})
            return [tuple(r) for r in con.execute(text(
                "SELECT model_id, src, action, dst, q, reward, visits FROM edges"
                " ORDER BY model_id, src, action")).all()]
    finally:
        engine.dispose()


def test_0003_keeps_the_data_and_takes_vector_and_q_less_edges(databases):
    url = databases.new("migrate3")
    before = _seed_0002(url)
    command.upgrade(alembic_config(url), "0003")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            assert con.execute(text("SELECT version_num FROM alembic_version")).scalar_one() \
                == "0003"
            assert [tuple(r) for r in con.execute(text(
                "SELECT model_id, src, action, dst, q, reward, visits FROM edges"
                " ORDER BY model_id, src, action")).all()] == before
            assert con.execute(text("SELECT count(*) FROM edges WHERE rewards IS NOT NULL"
                                    " OR q IS NULL")).scalar_one() == 0
            assert con.execute(text("SELECT count(*) FROM models WHERE components IS NOT NULL")
                               ).scalar_one() == 0
            ids = con.execute(text("SELECT id FROM models ORDER BY id")).scalars().all()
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
            assert con.execute(text("SELECT count(*) FROM edges")).scalar_one() == 4
        insp = inspect(engine)
        assert insp.get_pk_constraint("edges")["constrained_columns"] == [
            "model_id", "src", "action"]
        assert {i["name"]: i["column_names"] for i in insp.get_indexes("edges")} == {
            "ix_edges_src_dst_model": ["src", "dst", "model_id"],
            "ix_edges_model_dst": ["model_id", "dst"]}
        columns = {c["name"]: c for c in insp.get_columns("edges")}
        assert columns["q"]["nullable"] and columns["rewards"]["nullable"]
        if engine.dialect.name == "sqlite":
            with engine.connect() as con:
                sql = con.execute(text("SELECT sql FROM sqlite_master WHERE name = 'edges'")
                                  ).scalar_one()
            assert "WITHOUT ROWID" in sql.upper() and "ON DELETE CASCADE" in sql.upper()
        engine.dispose()
        # down again: what the old schema cannot hold goes, the rest stays
        command.downgrade(alembic_config(url), "0002")
        with engine.begin() as con:
            assert [tuple(r) for r in con.execute(text(
                "SELECT model_id, src, action, dst, q, reward, visits FROM edges"
                " ORDER BY model_id, src, action")).all()] == [r for r in before
                                                               if r[0] == ids[1]]
        assert "rewards" not in {c["name"] for c in inspect(engine).get_columns("edges")}
    finally:
        engine.dispose()


def test_0004_adds_snapshots_that_a_sealed_model_of_before_gets_and_loses_with_it(databases):
    url = databases.new("migrate4")
    command.upgrade(alembic_config(url), "0003")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, horizon)"
                             " VALUES ('e', 3, 1, 0, '[2]', 5)"))
            env_id = con.execute(text("SELECT id FROM envs")).scalar_one()
            con.execute(text(
                "INSERT INTO models (env_id, task, algorithm, gamma, version, status, revision)"
                " VALUES (:e, 't', 'external', 0.5, 1, 'ready', 4)"), {"e": env_id})
            model_id = con.execute(text("SELECT id FROM models")).scalar_one()
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                             " VALUES (:m, 0, 0, 1, 1.5, 2), (:m, 1, 0, 2, 0.5, 1)"),
                        {"m": model_id})
        engine.dispose()
        command.upgrade(alembic_config(url), "0004")
        with engine.begin() as con:
            assert con.execute(text("SELECT version_num FROM alembic_version")).scalar_one() \
                == "0004"
            assert con.execute(text("SELECT count(*) FROM edges")).scalar_one() == 2
            assert con.execute(text("SELECT count(*) FROM snapshots")).scalar_one() == 0
        engine.dispose()
        command.upgrade(alembic_config(url), "head")  # the code that writes it reads today's
        assert snapshots.store(engine, model_id)
        with engine.begin() as con:
            assert con.execute(text("SELECT revision, n_edges FROM snapshots")).one() == (4, 2)
            assert con.execute(text("SELECT count(*) FROM snapshot_chunks")).scalar_one() == 1
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": model_id})
            assert con.execute(text("SELECT count(*) FROM snapshots")).scalar_one() == 0
            assert con.execute(text("SELECT count(*) FROM snapshot_chunks")).scalar_one() == 0
        engine.dispose()
        command.downgrade(alembic_config(url), "0003")
        assert "snapshots" not in inspect(engine).get_table_names()
    finally:
        engine.dispose()


def test_0005_gives_built_in_envs_their_reward_names(databases):
    url = databases.new("migrate5")
    command.upgrade(alembic_config(url), "0004")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            for name, kind in (("g", "grid"), ("q", "query"), ("h", None), ("t", "test")):
                con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                                 "horizon, kind) VALUES (:n, 3, 1, 0, '[2]', 5, :k)"),
                            {"n": name, "k": kind})
        engine.dispose()
        command.upgrade(alembic_config(url), "0005")
        with engine.begin() as con:
            rows = con.execute(text("SELECT name, reward_names FROM envs ORDER BY name")).all()
        names = {n: (json.loads(r) if isinstance(r, str) else r) for n, r in rows}
        assert names == {"g": ["path", "gold", "hazard", "step-cost"],
                         "q": ["closeness", "coverage"], "h": None, "t": None}
        engine.dispose()
        command.downgrade(alembic_config(url), "0004")
        assert "reward_names" not in {c["name"] for c in inspect(engine).get_columns("envs")}
    finally:
        engine.dispose()


def test_0006_carries_every_env_over_as_deterministic(databases):
    url = databases.new("migrate6")
    command.upgrade(alembic_config(url), "0005")
    engine = make_engine(url)
    try:
        with engine.begin() as con:
            for name, kind in (("g", "grid"), ("h", None)):
                con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, "
                                 "horizon, kind) VALUES (:n, 3, 1, 0, '[2]', 5, :k)"),
                            {"n": name, "k": kind})
        engine.dispose()
        command.upgrade(alembic_config(url), "0006")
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
        engine.dispose()
        command.downgrade(alembic_config(url), "0005")
        assert "dynamics" not in {c["name"] for c in inspect(engine).get_columns("envs")}
        with engine.connect() as con:
            assert con.execute(text("SELECT count(*) FROM envs")).scalar_one() == 4
    finally:
        engine.dispose()


EDGE_ROWS = "SELECT model_id, src, action, dst, q, reward, rewards, visits FROM edges"


def test_0007_keys_edges_by_their_dst_and_carries_every_row_over(databases):
    url = databases.new("migrate7")
    command.upgrade(alembic_config(url), "0006")
    engine = make_engine(url)
    packed = struct.pack("<2d", 1.0, -2.0)
    try:
        with engine.begin() as con:
            con.execute(text("INSERT INTO envs (name, n_states, n_actions, start, goals, horizon)"
                             " VALUES ('e', 4, 2, 0, '[3]', 5)"))
            env_id = con.execute(text("SELECT id FROM envs")).scalar_one()
            for version, components in ((1, None), (2, '["a", "b"]')):
                con.execute(text(
                    "INSERT INTO models (env_id, task, algorithm, gamma, version, status,"
                    " revision, components) VALUES (:e, 't', 'external', 0.5, :v, 'ready', 1,"
                    " :c)"), {"e": env_id, "v": version, "c": components})
            scalar, vector = con.execute(text("SELECT id FROM models ORDER BY id")).scalars()
            con.execute(text(
                "INSERT INTO edges (model_id, src, action, dst, q, reward, visits) VALUES"
                " (:m, 0, 0, 1, 1.5, 0.25, 2), (:m, 0, 1, 2, -3.0, NULL, 0),"
                " (:m, 1, 0, 3, NULL, 1.0, 7)"), {"m": scalar})
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, rewards, visits)"
                             " VALUES (:m, 0, 0, 2, :r, 4), (:m, 2, 1, 3, :r, 1)"),
                        {"m": vector, "r": packed})
            before = [tuple(r) for r in con.execute(text(
                EDGE_ROWS + " ORDER BY model_id, src, action")).all()]
        engine.dispose()
        command.upgrade(alembic_config(url), "0007")
        with engine.begin() as con:
            assert con.execute(text("SELECT version_num FROM alembic_version")).scalar_one() \
                == "0007"
            assert [tuple(r) for r in con.execute(text(
                EDGE_ROWS + " ORDER BY model_id, src, action")).all()] == before
            # a second successor of one (s, a) fits now; the same (s, a, s') twice does not
            con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, reward, visits)"
                             " VALUES (:m, 0, 0, 2, 1.5, 0.5, 3)"), {"m": scalar})
            with pytest.raises(IntegrityError), con.begin_nested():
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (:m, 0, 0, 1, 1.0, 1)"), {"m": scalar})
            with pytest.raises(IntegrityError), con.begin_nested():  # the foreign key stands
                con.execute(text("INSERT INTO edges (model_id, src, action, dst, q, visits)"
                                 " VALUES (999, 0, 0, 1, 1.0, 1)"))
        insp = inspect(engine)
        assert insp.get_pk_constraint("edges")["constrained_columns"] == [
            "model_id", "src", "action", "dst"]
        assert {i["name"]: i["column_names"] for i in insp.get_indexes("edges")} == {
            "ix_edges_src_dst_model": ["src", "dst", "model_id"],
            "ix_edges_model_dst": ["model_id", "dst"]}
        columns = {c["name"]: c for c in insp.get_columns("edges")}
        assert columns["q"]["nullable"] and not columns["visits"]["nullable"]
        if engine.dialect.name == "sqlite":
            with engine.connect() as con:
                sql = con.execute(text("SELECT sql FROM sqlite_master WHERE name = 'edges'")
                                  ).scalar_one()
            assert "WITHOUT ROWID" in sql.upper() and "ON DELETE CASCADE" in sql.upper()
        with engine.begin() as con:
            con.execute(text("DELETE FROM models WHERE id = :m"), {"m": vector})  # cascades
            assert con.execute(text("SELECT count(*) FROM edges")).scalar_one() == 4
        engine.dispose()
        # down again: the (s, a) with two successors has no form in the old key and goes
        command.downgrade(alembic_config(url), "0006")
        with engine.begin() as con:
            assert [tuple(r) for r in con.execute(text(
                EDGE_ROWS + " ORDER BY model_id, src, action")).all()] == [
                r for r in before if r[0] == scalar and (r[1], r[2]) != (0, 0)]
        assert inspect(engine).get_pk_constraint("edges")["constrained_columns"] == [
            "model_id", "src", "action"]
    finally:
        engine.dispose()
