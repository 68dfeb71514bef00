"""The OpenAPI document: it renders, and every route's request and response bodies come with
examples; errors are documented as problem+json."""

from __future__ import annotations

from typing import Any

import pytest

from app.contract.aliases import AliasOut
from app.contract.compose import COMPOSE_RESPONSE_EXAMPLE, BatchComposeResponse, ComposeResponse
from app.contract.envs import EnvCreate, EnvOut, Subgraph
from app.contract.fronts import FrontRequest, FrontResponse
from app.contract.models import EdgePage, ModelCreate, ModelOut, ModelPage, QTableJson
from app.service.schemas import ComposeRequest

ROUTES = {
    ("get", "/health"), ("get", "/ready"), ("post", "/envs"), ("get", "/envs"),
    ("get", "/envs/{name}"), ("get", "/envs/{name}/subgraph"), ("get", "/envs/{name}/aliases"),
    ("get", "/envs/{name}/aliases/{task}/{alias}"),
    ("delete", "/envs/{name}/aliases/{task}/{alias}"), ("post", "/envs/{name}/models"),
    ("post", "/models/{model_id}/edges"), ("put", "/models/{model_id}/qtable"),
    ("post", "/models/{model_id}/seal"), ("get", "/models"), ("get", "/models/{model_id}"),
    ("delete", "/models/{model_id}"), ("get", "/models/{model_id}/edges"),
    ("put", "/models/{model_id}/aliases/{alias}"), ("post", "/compose"), ("post", "/front"),
}


@pytest.fixture(scope="module")
def doc(server) -> dict[str, Any]:
    import httpx

    response = httpx.get(f"{server.base_url}/openapi.json")
    assert response.status_code == 200
    return dict(response.json())


def resolve(doc, schema):
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[1]
        schema = doc["components"]["schemas"][name]
    return schema


def has_example(doc, media: dict[str, Any]) -> bool:
    if "example" in media or "examples" in media:
        return True
    schema = resolve(doc, media.get("schema", {}))
    if schema.get("examples"):
        return True
    return schema.get("type") == "array" and bool(resolve(doc, schema["items"]).get("examples"))


def operations(doc):
    for path, item in doc["paths"].items():
        for method, op in item.items():
            yield method, path, op


def refs(node):
    if isinstance(node, dict):
        if "$ref" in node:
            yield node["$ref"]
        for value in node.values():
            yield from refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from refs(value)


def test_every_reference_resolves(doc):
    schemas = doc["components"]["schemas"]
    missing = {r for r in refs(doc) if r.rsplit("/", 1)[1] not in schemas}
    assert missing == set()
    assert all(r.startswith("#/components/schemas/") for r in refs(doc))


def test_every_route_is_documented(doc):
    assert {(m, p) for m, p, _ in operations(doc)} == ROUTES


def test_every_body_has_examples(doc):
    missing = []
    for method, path, op in operations(doc):
        for media_type, media in op.get("requestBody", {}).get("content", {}).items():
            if not has_example(doc, media):
                missing.append((method, path, "request", media_type))
        responses = op["responses"]
        assert any(code.startswith("2") for code in responses), (method, path)
        for code, response in responses.items():
            for media_type, media in response.get("content", {}).items():
                if not has_example(doc, media):
                    missing.append((method, path, code, media_type))
    assert missing == []


def test_errors_are_problems(doc):
    assert "Problem" in doc["components"]["schemas"]
    assert "HTTPValidationError" not in doc["components"]["schemas"]
    for method, path, op in operations(doc):
        for code, response in op["responses"].items():
            if int(code) >= 400:
                assert set(response["content"]) == {"application/problem+json"}, (
                    method, path, code)
        if path not in ("/health", "/ready"):
            assert "401" in op["responses"], (method, path)
            assert {"bearer": []} in op["security"]
        if "requestBody" in op:
            assert "413" in op["responses"], (method, path)
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    compose_errors = doc["paths"]["/compose"]["post"]["responses"]
    assert compose_errors["422"]["content"]["application/problem+json"]["example"]["status"] \
        == 422


def test_the_main_bodies_are_documented_by_content_type(doc):
    ingest = doc["paths"]["/models/{model_id}/edges"]["post"]["requestBody"]["content"]
    assert set(ingest) == {"application/x-ndjson"}
    qtable = doc["paths"]["/models/{model_id}/qtable"]["put"]["requestBody"]["content"]
    assert {"application/json", "application/octet-stream", "application/x-npy",
            "application/x-npz"} <= set(qtable)
    assert doc["paths"]["/models"]["get"]["responses"]["200"]["content"]["application/json"][
        "schema"]["$ref"].endswith("/ModelPage")


@pytest.mark.parametrize(
    "model",
    [EnvCreate, EnvOut, ModelCreate, ModelOut, ModelPage, EdgePage, AliasOut, QTableJson,
     ComposeRequest, ComposeResponse, BatchComposeResponse, FrontRequest, FrontResponse,
     Subgraph],
)
def test_schema_examples_are_valid(model):
    examples = model.model_json_schema()["examples"]
    assert examples
    for example in examples:
        model.model_validate(example)


def test_compose_response_example_round_trips():
    out = ComposeResponse.model_validate(COMPOSE_RESPONSE_EXAMPLE)
    assert out.model_dump(by_alias=True, mode="json")["return"] == 5.0


def test_the_docs_page_renders(server):
    import httpx

    response = httpx.get(f"{server.base_url}/docs")
    assert response.status_code == 200 and "swagger" in response.text.lower()
