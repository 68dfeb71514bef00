"""``qstore serve``: the API server, its schema upgraded first."""

from __future__ import annotations

import argparse
import os
from typing import Any


def add_parsers(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("serve", help="run the API server (upgrades the schema first)")
    p.add_argument("--database-url", help="default: QSTORE_DATABASE_URL or sqlite:///./qstore.db")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8000, help="port to listen on (default 8000)")
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes on the one port (default 1); with 2 or more, one "
                   "that dies is replaced and the requests it had in flight logged")
    p.add_argument("--log-level", default="info",
                   choices=["critical", "error", "warning", "info", "debug", "trace"],
                   help="uvicorn's and qstore's log level (default info)")
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> None:
    import uvicorn

    from app.service.api.http_protocol import PROTOCOL
    from app.service.config import get_settings
    from app.service.inflight import Supervisor
    from app.service.store.db import upgrade

    if args.database_url:
        os.environ["QSTORE_DATABASE_URL"] = args.database_url
    get_settings.cache_clear()
    upgrade(get_settings().database_url)
    # ws="none": the service has no WebSocket route, and an upgrade request is answered as
    # HTTP, a problem (the Guard), instead of by a WebSocket library's text/plain 403
    config = uvicorn.Config(
        "app.service.main:create_app", factory=True, host=args.host, port=args.port,
        log_level=args.log_level, workers=args.workers, http=PROTOCOL, ws="none",
        log_config=_log_config(args.log_level),
    )
    if config.workers > 1:
        Supervisor(config, sockets=[config.bind_socket()]).run()
    else:
        uvicorn.Server(config).run()


def _log_config(level: str) -> dict[str, Any]:
    """uvicorn's logging, with qstore's own loggers (``app.*``: env builds, cold graph
    builds, snapshots) on its handler at the same level; without this only their warnings
    reached stderr."""
    import copy

    from uvicorn.config import LOGGING_CONFIG

    config: dict[str, Any] = copy.deepcopy(LOGGING_CONFIG)
    config["loggers"]["app"] = {"handlers": ["default"], "propagate": False,
                                "level": "DEBUG" if level == "trace" else level.upper()}
    return config
