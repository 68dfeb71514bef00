"""The contract's bodies as the service validates them, where only the service knows the values.

:mod:`app.contract` is shared with clients and loads no solver, so its ``solver`` is any text;
here a request's ``solver`` must name an entry of the solver registry — read when the request
is validated and when the OpenAPI document is made, so a solver registered after import (a
test's) is composable and listed.
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import GetCoreSchemaHandler, GetJsonSchemaHandler
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema, PydanticCustomError, core_schema

from app.contract import compose
from app.solvers.registry import REGISTRY


def _expected() -> str:
    # as pydantic words a Literal's: 'a', 'b' or 'c'
    names = [repr(name) for name in REGISTRY]
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def _registered(value: Any) -> str:
    if isinstance(value, str) and value in REGISTRY:
        return value
    expected = _expected()
    raise PydanticCustomError("literal_error", "Input should be {expected}",
                              {"expected": expected})


class _RegisteredSolver:
    """The names of :data:`~app.solvers.registry.REGISTRY`: the 422 and the OpenAPI ``enum`` of
    a ``Literal`` of them, as of the moment they are needed."""

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler
                                     ) -> CoreSchema:
        return core_schema.no_info_plain_validator_function(_registered)

    @classmethod
    def __get_pydantic_json_schema__(cls, schema: CoreSchema, handler: GetJsonSchemaHandler
                                     ) -> JsonSchemaValue:
        return {"enum": list(REGISTRY), "type": "string"}


SolverName = Annotated[str, _RegisteredSolver]
"""``solver`` in ``POST /compose``: a name of :data:`app.solvers.registry.REGISTRY`."""


class ComposeRequest(compose.ComposeRequest):
    __doc__ = compose.ComposeRequest.__doc__

    solver: SolverName = "exact"
