"""Migration 0002 (aliases; model ids never reused on SQLite) on a store that has data."""

from __future__ import annotations

from alembic import command
from sqlalchemy import inspect, text

from app.store.db import alembic_config, make_engine, upgrade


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
        upgrade(url)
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
