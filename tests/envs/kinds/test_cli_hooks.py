"""What each built-in kind brings to the command line and the recorder (its hooks): the
options of ``qstore train --env KIND`` and the params they make, how ``qstore env show`` and
``qstore compose`` print its envs, and the Gymnasium env ``qstore record`` runs."""

from __future__ import annotations

import argparse

import pytest

from app.cli.train import kind_options
from app.envs.kinds.query.model import features_for
from app.envs.options import OptionError
from app.envs.registry import build, get_kind


def parsed(kind: str, *argv: str) -> argparse.Namespace:
    options = get_kind(kind).cli
    assert options is not None
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default=kind)
    options.add(parser.add_argument_group(options.title))
    return parser.parse_args(list(argv))


def params(kind: str, *argv: str) -> dict[str, object]:
    options = get_kind(kind).cli
    assert options is not None
    return options.params(parsed(kind, *argv))


def test_each_kinds_options_show_once_in_order() -> None:
    shown = kind_options()
    assert [o.title for o in shown] == [
        "grid (--env grid)", "query refinement (--env query)",
        "gymnasium, mo-gymnasium (--env gymnasium | mo-gymnasium)"]
    assert get_kind("gymnasium").cli is get_kind("mo-gymnasium").cli


def test_the_grid_options_make_params_the_kind_builds() -> None:
    made = params("grid", "--size", "4", "--moves", "4", "--slip", "0.1")
    assert made == {"size": 4, "moves": 4, "hazard_seed": 0, "slip": 0.1}
    assert build("grid", made).stochastic
    assert build("grid", params("grid")).model.n_states == 64  # the defaults: 8 × 8


def test_the_query_options_read_counts_keywords_and_targets() -> None:
    assert params("query", "--features", "3")["features"] == list(features_for(3))
    assert params("query", "--features", "zoom, lens,")["features"] == ["zoom", "lens"]
    assert params("query", "--target", "12")["target"] == 12
    assert params("query", "--target", "B00X ")["target"] == "B00X"
    assert params("query", "--no-wrap")["wrap"] is False
    with pytest.raises(ValueError, match=r"1\.\.11 keywords"):
        params("query", "--features", "40")


def test_the_farama_options_need_an_id_and_json_kwargs() -> None:
    assert params("mo-gymnasium", "--id", "deep-sea-treasure-v0") == {
        "id": "deep-sea-treasure-v0", "kwargs": {}}
    assert params("gymnasium", "--id", "FrozenLake-v1", "--kwargs", '{"is_slippery": false}'
                  )["kwargs"] == {"is_slippery": False}
    with pytest.raises(OptionError, match="--env mo-gymnasium needs --id"):
        params("mo-gymnasium")
    with pytest.raises(OptionError, match="--kwargs is not JSON"):
        params("gymnasium", "--id", "x", "--kwargs", "{")
    with pytest.raises(OptionError, match="--kwargs must be a JSON object"):
        params("gymnasium", "--id", "x", "--kwargs", "[1]")


def test_how_env_show_describes_each_kinds_params() -> None:
    assert get_kind("grid").describe({"size": 4, "slip": None}) == '{"size":4}'
    farama = get_kind("mo-gymnasium")
    assert farama.describe({"id": "fruit-tree-v0", "seed": 0, "method": "bfs"}) == "fruit-tree-v0"
    assert farama.describe({"id": "fruit-tree-v0", "kwargs": {"depth": 7}}) == \
        'fruit-tree-v0 {"depth":7}'


def test_only_the_grid_draws_a_path_as_text() -> None:
    # right, right, down, down on a 3-grid, from S to T: the gold at (1, 1) missed
    picture = get_kind("grid").text_picture({"size": 3}, [0, 1, 2, 5, 8])
    assert picture == "S → ↓\n· G ↓\n· · T"
    assert get_kind("grid").text_picture({}, [0, 1]) is None
    assert get_kind("query").text_picture({}, [0, 1]) is None


def test_a_built_in_kind_leaves_the_recorder_its_model() -> None:
    assert get_kind("grid").gym_env({"size": 3}) is None
    assert get_kind("query").gym_env({}) is None
