"""The store: tables, the database engine, the repository (all SQL), ingest, graph loading."""
