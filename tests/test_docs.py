"""The README's reference tables match the code: the CLI's options, the settings, the routes."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from app.cli import build_parser
from app.config import Settings

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
OPERATING = (ROOT / "docs" / "operating.md").read_text(encoding="utf-8")


def table_rows(heading: str, text: str = README) -> list[list[str]]:
    """The body rows of the first table after ``heading`` in ``text``, split into cells."""
    section = text[text.index(heading):]
    start = section.index("\n| ")
    lines = []
    for line in section[start + 1:].splitlines():
        if not line.startswith("|"):
            break
        lines.append(line)
    cells = [[c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]] for line in lines]
    return cells[2:]  # past the header and its rule


def commands(parser: argparse.ArgumentParser, name: str = "qstore") -> dict[str, set[str]]:
    """Each leaf command's options (``--help`` aside)."""
    found: dict[str, set[str]] = {}
    options: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub, subparser in action.choices.items():
                found.update(commands(subparser, f"{name} {sub}"))
        elif action.option_strings and "--help" not in action.option_strings:
            options.add(max(action.option_strings, key=len))
    if options:
        found[name] = options
    return found


def test_the_command_table_names_every_option_of_every_command():
    documented = {}
    for command, options in table_rows("### Every command and option"):
        name = " ".join(w for w in command.strip("`").split() if not w.isupper()
                        and not w.startswith("["))
        documented[name] = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", options))
    assert documented == commands(build_parser())


def env_names(cell: str) -> list[str]:
    return re.findall(r"`(QSTORE_[A-Z_]+)`", cell)


def test_the_configuration_table_is_the_settings_class():
    documented: dict[str, str] = {}
    rows = table_rows("## Configuration") + table_rows("## Settings", OPERATING)
    for names, defaults, _ in rows:
        values = re.findall(r"`([^`]+)`", defaults) or [defaults]
        assert len(values) == len(env_names(names)), (names, defaults)
        documented.update(zip(env_names(names), values, strict=True))
    fields = Settings.model_fields
    assert set(documented) == {f"QSTORE_{f.upper()}" for f in fields}
    for name, field in fields.items():
        default = field.default
        shown = "unset" if default is None else format(default, "g") if isinstance(
            default, float) else str(default)
        assert documented[f"QSTORE_{name.upper()}"] == shown, name


ROUTE = re.compile(r"`((?:GET|POST|PUT|DELETE)(?:`/`(?:GET|POST|PUT|DELETE))*) (/[^`\[?]*)"
                   r"(?:\[?\?([^`\]]*)\]?)?`")


def documented_routes() -> dict[tuple[str, str], set[str]]:
    """``(method, path)`` → the query parameters the REST table shows."""
    routes: dict[tuple[str, str], set[str]] = {}
    for row in table_rows("### The REST API"):
        for methods, path, query in ROUTE.findall(row[0]):
            path = path.replace("{id}", "{model_id}")
            params = set(re.findall(r"(\w+)=", query))
            for method in methods.split("`/`"):
                routes.setdefault((method, path), set()).update(params)
    return routes


@pytest.fixture(scope="module")
def openapi(tmp_path_factory) -> dict:
    from app.main import create_app

    url = f"sqlite:///{tmp_path_factory.mktemp('docs') / 'qstore.db'}"  # never opened
    return create_app(Settings(database_url=url)).openapi()


def test_the_rest_table_has_every_route_and_no_other(openapi):
    real = {(method.upper(), path): {p["name"] for p in op.get("parameters", [])
                                     if p["in"] == "query"}
            for path, ops in openapi["paths"].items() for method, op in ops.items()}
    assert documented_routes() == real


def test_every_field_the_rest_table_names_is_one_the_schemas_have(openapi):
    fields = {name for schema in openapi["components"]["schemas"].values()
              for name in schema.get("properties", {})}
    named = set()
    for row in table_rows("### The REST API"):
        for code in re.findall(r"`([^`]*\{[^`]*)`", row[1]):  # the JSON shapes, `{…}`
            named.update(re.findall(r"[{,]\s*([a-z_][a-z_0-9]*)\??(?=\s*[,}:])", code))
    assert len(named) > 50  # the shapes were read
    assert named <= fields, named - fields


def test_the_benchmarks_line_names_every_benchmark():
    from app.cli import BENCHES

    listed = re.search(r"`qstore bench \[([a-z|]+)\]", README)
    assert listed is not None
    assert sorted(listed.group(1).split("|")) == sorted(BENCHES)
