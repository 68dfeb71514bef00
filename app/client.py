"""A small HTTP client for the qstore API, used by workers, the CLI and the demo."""

from __future__ import annotations

import time
from typing import Any

import httpx

from app.schemas import EnvCreate, ModelCreate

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
        return response.json() if response.content else None

    def health(self) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", "/health")
        return result

    def ensure_env(self, env: EnvCreate) -> dict[str, Any]:
        """The env of that name, registering it first if the store lacks it."""
        try:
            created: dict[str, Any] = self.request(
                "POST", "/envs", json=env.model_dump(mode="json")
            )
            return created
        except ApiError as exc:
            if exc.status != 409:
                raise
        existing: dict[str, Any] = self.request("GET", f"/envs/{env.name}")
        return existing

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
        result: dict[str, Any] = self.request("POST", f"/models/{model_id}/seal")
        return result

    def get_model(self, model_id: int) -> dict[str, Any]:
        result: dict[str, Any] = self.request("GET", f"/models/{model_id}")
        return result

    def compose(self, body: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = self.request("POST", "/compose", json=body)
        return result


def wait_until_up(base_url: str, timeout: float = 30.0) -> None:
    """Poll ``/health`` until the server answers."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            if httpx.get(f"{base_url.rstrip('/')}/health", timeout=2.0).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"qstore at {base_url} did not come up in {timeout:.0f} s")
        time.sleep(0.1)
