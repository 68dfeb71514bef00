"""``qstore compose`` and ``qstore front``'s terms, as the parser reads them."""

from __future__ import annotations

import argparse

import pytest

from app.cli import compose


@pytest.mark.parametrize(("text", "term"), [
    ("7", {"model": 7}),
    ("path@latest:2", {"model": "path@latest", "weight": 2.0}),
    ("7/time:-1", {"model": 7, "weight": -1.0, "component": "time"}),
    ("explore@v1.2/treasure", {"model": "explore@v1.2", "component": "treasure"}),
    ("cost=explore@latest/time", {"model": "explore@latest", "component": "time",
                                  "name": "cost"}),
])
def test_a_term_may_name_a_component(text: str, term: dict[str, object]) -> None:
    assert compose._parse_term(text) == term


@pytest.mark.parametrize("text", ["x", "7/", "7/time:w", "/time", "=7"])
def test_bad_terms_are_refused(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="COMPONENT"):
        compose._parse_term(text)


def test_a_front_term_may_name_a_component() -> None:
    assert compose._parse_model("explore@latest/time") == {"model": "explore@latest",
                                                       "component": "time"}
    assert compose._parse_model("7") == {"model": 7}
    with pytest.raises(argparse.ArgumentTypeError, match="COMPONENT"):
        compose._parse_model("7/")
