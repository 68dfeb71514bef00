"""Schemathesis against ``/openapi.json`` on both databases: generated requests for every
operation, no 5xx, and every documented response matches its schema; and its own runner
with every phase and check.

Schemathesis's own pytest plugin does not run under pytest 9, so the test drives its Python
API: each operation's case strategy under Hypothesis, each case sent to the live server and
checked. Bounded: a few examples per operation and mode (``MAX_EXAMPLES``), no shrinking.
The server has a database of its own, so random writes touch no other test's data.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from app.sdk.client import Client
from app.sdk.server_process import running_server
from tests.reliability import st_hooks  # registers the serializers too

pytestmark = pytest.mark.slow

MAX_EXAMPLES = 25


@pytest.fixture(scope="module")
def api_server(databases) -> Iterator[str]:
    with running_server(databases.new("schemathesis")) as base, Client(base) as client:
        # something to find: an env, a sealed model with edges and one in training
        client.http.post("/envs", json={"name": "st", "n_states": 4, "n_actions": 2,
                                        "goals": [3]})
        for _ in range(2):
            client.http.post("/envs/st/models", json={"task": "t", "algorithm": "external",
                                                      "gamma": 0.9})
        client.post_edges(1, b'{"src":0,"action":0,"dst":3,"q":1.0,"reward":1.0,"visits":1}\n')
        client.seal(1)
        yield base


PROBLEM = "application/problem+json"


def conforms(ctx: Any, response: Any, case: Any) -> bool | None:
    """A success matches its documented schema and media type; an error is an RFC 9457
    problem whose ``status`` is the response's.

    (FastAPI documents a 422 as its own ``HTTPValidationError`` in ``application/json``,
    while qstore answers every error as a problem: see the report on the OpenAPI document.)
    """
    media = (response.headers.get("content-type") or [""])[0].split(";")[0].strip()
    if response.status_code >= 400:
        assert media == PROBLEM, f"{response.status_code} answered as {media!r}, not a problem"
        body = json.loads(response.content)
        assert isinstance(body, dict) and {"type", "title", "status", "detail"} <= body.keys()
        assert body["status"] == response.status_code and isinstance(body["detail"], str)
        return True
    content_type_conformance(ctx, response, case)
    return response_schema_conformance(ctx, response, case)


CHECKS = [not_a_server_error, conforms, status_code_conformance]
"""No 5xx; every response as documented, and of a status the operation documents."""


def run_operation(operation: Any, base_url: str, mode: GenerationMode, examples: int) -> int:
    """Hypothesis-generated cases of one operation, each sent and checked; returns how many
    were sent."""
    sent = 0

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
              phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    def check(case: Any) -> None:
        nonlocal sent
        sent += 1
        case.call_and_validate(base_url=base_url, checks=CHECKS, timeout=30)

    check()
    return sent


def test_api_conforms_to_its_openapi_schema(api_server):
    """Every operation of the live server's ``/openapi.json``, with valid and invalid data."""
    schema = schemathesis.openapi.from_url(f"{api_server}/openapi.json")
    failures, operations, sent = [], [], 0
    for result in schema.get_all_operations():
        operation = result.ok()
        operations.append(operation.label)
        for mode, examples in ((GenerationMode.POSITIVE, MAX_EXAMPLES),
                               (GenerationMode.NEGATIVE, MAX_EXAMPLES // 2)):
            try:
                sent += run_operation(operation, api_server, mode, examples)
            except Unsatisfiable:  # no invalid request exists: nothing to send
                assert mode is GenerationMode.NEGATIVE, operation.label
            except (Exception, BaseExceptionGroup) as exc:  # all operations run and report
                failures.append(f"{operation.label} ({mode.value}): {exc}")
    assert len(operations) >= 8 and sent >= 10 * len(operations), (operations, sent)
    assert not failures, "\n\n".join(failures)


ALL_PHASES = "examples,coverage,fuzzing,stateful"
NOT_CHECKED = "positive_data_acceptance"
"""A schema-valid request may still be refused: over a cap set at run time (``limit``), the
implicit alias ``latest``, a reference to nothing. Those 422s are the contract."""


def test_every_phase_and_check_of_schemathesis_passes(api_server, tmp_path):
    """``st run`` with every phase (the coverage phase sends undeclared methods, wants 405 and
    ``Allow``) and every check but :data:`NOT_CHECKED`: no failure, no error."""
    hooks = Path(st_hooks.__file__)
    st = Path(sys.executable).with_name("st")
    run = subprocess.run(
        [str(st), "run", f"{api_server}/openapi.json", "--phases", ALL_PHASES,
         "--checks", "all", "--exclude-checks", NOT_CHECKED, "--max-examples", "10",
         "--generation-deterministic", "--no-color", "--workers", "2",
         "--request-timeout", "60"],  # the first JSON Q-table starts the parser process
        env={**os.environ, "SCHEMATHESIS_HOOKS": str(hooks)}, cwd=tmp_path,
        capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:]
    tested = re.search(r"Tested: (\d+)", run.stdout)
    assert tested is not None and int(tested.group(1)) >= 15, run.stdout[-3000:]
    for phase in ("Examples", "Coverage", "Fuzzing", "Stateful"):
        assert phase in run.stdout, phase
