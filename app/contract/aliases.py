"""``/models/{id}/aliases``, ``/envs/{name}/aliases``: MLflow-style aliases."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel

from app.contract.common import UtcDatetime, examples


class AliasOut(BaseModel):
    model_config = examples({"env": "grid-8", "task": "gold", "alias": "champion",
                              "model": 2, "version": 1, "status": "ready",
                              "updated_at": "2026-01-05T10:00:00Z"})

    env: str
    task: str
    alias: str
    model: int
    version: int
    status: Literal["training", "ready"]
    updated_at: UtcDatetime | None
    """``None`` for ``latest``, which follows the newest ready version by itself."""
