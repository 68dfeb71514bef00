"""The docs hold together: the reference tables match the code (the CLI's options, the settings,
the routes, the solvers, the env kinds), every relative link resolves inside the repository, and
the README stays a newcomer's page."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from app.cli import build_parser
from app.service.config import Settings

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
DOCS = ROOT / "docs"


def doc(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def table_rows(text: str, heading: str) -> list[list[str]]:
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
    for command, options in table_rows(doc("reference/cli.md"), "## Every command and option"):
        name = " ".join(w for w in command.strip("`").split() if not w.isupper()
                        and not w.startswith("["))
        documented[name] = set(re.findall(r"(?<![\w-])--[a-z][a-z-]*", options))
    assert documented == commands(build_parser())


def env_names(cell: str) -> list[str]:
    return re.findall(r"`(QSTORE_[A-Z_]+)`", cell)


def test_the_configuration_table_is_the_settings_class():
    documented: dict[str, str] = {}
    rows = (table_rows(doc("reference/configuration.md"), "# Configuration")
            + table_rows(doc("operating.md"), "## Settings"))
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
    for row in table_rows(doc("reference/rest.md"), "# The REST API"):
        for methods, path, query in ROUTE.findall(row[0]):
            path = path.replace("{id}", "{model_id}")
            params = set(re.findall(r"(\w+)=", query))
            for method in methods.split("`/`"):
                routes.setdefault((method, path), set()).update(params)
    return routes


@pytest.fixture(scope="module")
def openapi(tmp_path_factory) -> dict:
    from app.service.main import create_app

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
    for row in table_rows(doc("reference/rest.md"), "# The REST API"):
        for code in re.findall(r"`([^`]*\{[^`]*)`", row[1]):  # the JSON shapes, `{…}`
            named.update(re.findall(r"[{,]\s*([a-z_][a-z_0-9]*)\??(?=\s*[,}:])", code))
    assert len(named) > 50  # the shapes were read
    assert named <= fields, named - fields


def test_the_benchmarks_line_names_every_benchmark():
    from app.cli.lab import BENCHES

    listed = re.search(r"`qstore bench \[([a-z|]+)\]", doc("benchmarks.md"))
    assert listed is not None
    assert sorted(listed.group(1).split("|")) == sorted(BENCHES)


def test_the_solver_table_names_every_solver():
    from app.solvers.registry import SOLVER_NAMES

    rows = table_rows(doc("reference/solvers.md"), "# The solvers")
    assert sorted(re.sub(r"`| \(default\)", "", row[0]) for row in rows) == sorted(SOLVER_NAMES)


def test_the_env_kinds_table_names_every_kind_and_its_params():
    from dataclasses import fields

    from app.envs.registry import get_kind, kind_names

    # a cell names each setting in backticks, its default in parentheses after it
    documented = {row[0].strip("`"): set(re.findall(r"`([a-z_]+)`",
                                                    re.sub(r"\([^)]*\)", "", row[1])))
                  for row in table_rows(doc("reference/env-kinds.md"), "# Env kinds")}
    assert documented == {name: {f.name for f in fields(get_kind(name).params_type)}
                          for name in kind_names()}


def markdown_files() -> list[Path]:
    tracked = [ROOT / "README.md", *DOCS.rglob("*.md"), *(ROOT / "examples").rglob("*.md")]
    return sorted(p for p in tracked if ".venv" not in p.parts)


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def test_every_relative_link_resolves_inside_the_repository():
    checked = 0
    for page in markdown_files():
        text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            path = (page.parent / target.partition("#")[0]).resolve()
            where = f"{page.relative_to(ROOT)}: {target}"
            assert path.is_relative_to(ROOT), f"{where} leaves the repository"
            assert path.exists(), f"{where} does not exist"
            checked += 1
    assert checked > 40  # the pages were read


def test_the_readme_is_a_newcomers_page():
    assert len(README.splitlines()) <= 250
    first = re.search(r"```sh\n(.*?)```", README, flags=re.S)
    assert first is not None and README.index("## Quick start") < first.start()
    assert first.group(1).split("\n")[:-1] == ["make demo", "make test"]
