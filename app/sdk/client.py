"""A small HTTP client for the qstore API, used by workers, the CLI and the demo."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import orjson

from app.contract.envs import EnvCreate
from app.contract.models import ModelCreate

RETRY_STATUSES = frozenset({502, 503, 504})


class ApiError(Exception):
    """The server answered with a problem; ``problem`` is its RFC 9457 body."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        super().__init__(f"{status} {problem.get('title', '')}: {problem.get('detail', '')}")
        self.status = status
        self.problem = problem


class Client:
    def __init__(
        self, base_url: str, *, timeout: float = 120.0, retries: int = 5, backoff: float = 0.2,
        token: str | None = None,
    ) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.http = httpx.Client(base_url=base_url.rstrip("/"), timeout=timeout, headers=headers)
        self.retries = retries
        self.backoff = backoff

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, url: str, **kwargs: Any) -> Any:
        """Send, retrying transport errors and 502/503/504 with exponential backoff: every
        write qstore takes is idempotent or checked, so a retry is safe."""
        for attempt in range(self.retries + 1):
            try:
                response = self.http.request(method, url, **kwargs)
            except httpx.TransportError:
                if attempt == self.retries:
                    raise
            else:
                if response.status_code not in RETRY_STATUSES or attempt == self.retries:
                    break
            time.sleep(self.backoff * 2**attempt)
        if response.status_code >= 400:
            try:
                problem = response.json()
            except ValueError:
                problem = {"title": response.reason_phrase, "detail": response.text}
            raise ApiError(response.status_code, problem)
        # orjson: a batch compose's answer runs to megabytes, which json parses ten times slower
        return orjson.loads(response.content) if response.content else None

    def health(self) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", "/health")
        return result

    def ensure_env(self, env: EnvCreate) -> dict[str, Any]:
        """The env of that name, registering it first if the store lacks it."""
        try:
            # only the fields set: the server fills in the rest of an env of a registered kind
            created: dict[str, Any] = self.request(
                "POST", "/envs", json=env.model_dump(mode="json", exclude_unset=True)
            )
            return created
        except ApiError as exc:
            if exc.status != 409:
                raise
        return self.get_env(env.name)

    def get_env(self, name: str) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", f"/envs/{name}")
        return result

    def create_model(self, env: str, model: ModelCreate) -> dict[str, Any]:
        result: dict[str, Any] = self.request(
            "POST", f"/envs/{env}/models", json=model.model_dump(mode="json")
        )
        return result

    def post_edges(self, model_id: int, ndjson: bytes) -> int:
        result = self.request(
            "POST", f"/models/{model_id}/edges", content=ndjson,
            headers={"Content-Type": "application/x-ndjson"},
        )
        return int(result["accepted"])

    def seal(self, model_id: int) -> dict[str, Any]:
        """Seal a model; a retry whose first attempt did seal it finds it ready already."""
        try:
            result: dict[str, Any] = self.request("POST", f"/models/{model_id}/seal")
        except ApiError as exc:
            if exc.status != 409:
                raise
            model = self.get_model(model_id)
            if model["status"] != "ready":
                raise
            return model
        return result

    def get_model(self, model_id: int) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", f"/models/{model_id}")
        return result

    def compose(self, body: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = self.request("POST", "/compose", json=body)
        return result

    def front(self, body: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = self.request("POST", "/front", json=body)
        return result

    def iter_models(
        self, *, env: str | None = None, task: str | None = None, status: str | None = None,
        page_size: int = 500,
    ) -> Iterator[dict[str, Any]]:
        """Every model matching the filters, following the pages' cursors."""
        params: dict[str, Any] = {k: v for k, v in
                                  (("env", env), ("task", task), ("status", status)) if v}
        yield from self._pages("/models", {**params, "limit": page_size})

    def iter_edges(
        self, model_id: int, *, src: int | None = None, dst: int | None = None,
        page_size: int = 1000,
    ) -> Iterator[dict[str, Any]]:
        """A model's edges in ``(src, action)`` order, following the pages' cursors."""
        params: dict[str, Any] = {k: v for k, v in (("src", src), ("dst", dst)) if v is not None}
        yield from self._pages(f"/models/{model_id}/edges", {**params, "limit": page_size})

    def _pages(self, url: str, params: dict[str, Any]) -> Iterator[dict[str, Any]]:
        while True:
            page = self.request("GET", url, params=params)
            yield from page["items"]
            if page["next_cursor"] is None:
                return
            params = {**params, "cursor": page["next_cursor"]}

    def put_qtable(
        self, model_id: int, body: bytes, content_type: str = "application/octet-stream",
        seal: bool = False,
    ) -> dict[str, Any]:
        """Upload a Q-table (``.npy``/``.npz`` bytes, or JSON with ``application/json``)."""
        result: dict[str, Any] = self.request(
            "PUT", f"/models/{model_id}/qtable", content=body,
            headers={"Content-Type": content_type}, params={"seal": "true"} if seal else None,
        )
        return result

    def set_alias(self, model_id: int, alias: str) -> dict[str, Any]:
        result: dict[str, Any] = self.request("PUT", f"/models/{model_id}/aliases/{alias}")
        return result

    def delete_model(self, model_id: int) -> None:
        self.request("DELETE", f"/models/{model_id}")


def path_moves(answer: dict[str, Any]) -> str:
    """A compose answer's path, one action name a step (its number where it has none)."""
    return " ".join(s["action_name"] or str(s["action"]) for s in answer["path"])


def wait_until_up(base_url: str, timeout: float = 30.0, warm: bool = False) -> None:
    """Poll ``/health`` until the server answers; with ``warm``, ``/ready`` until its kernels
    are compiled too (``status`` no longer ``warming``)."""
    deadline = time.monotonic() + timeout
    path = "/ready" if warm else "/health"
    while True:
        try:
            response = httpx.get(f"{base_url.rstrip('/')}{path}", timeout=2.0)
            if response.status_code == 200 and response.json()["status"] == "ok":
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"qstore at {base_url} did not come up in {timeout:.0f} s")
        time.sleep(0.1)
