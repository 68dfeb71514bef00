"""The store: tables, the database engine, one module of SQL per aggregate (envs, models,
aliases, edges, staging), the one staged write path, snapshots, graph loading."""
