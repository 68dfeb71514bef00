"""The fronts on MO-Gymnasium's own envs, imported by id (app/envs/kinds/farama/importer.py, the
extra ``gym``) and solved on their full models: the Pareto front equals the env's published
``pareto_front(γ)``, the CCS its convex-hull subset."""

from __future__ import annotations

import numpy as np
import pytest

from app.rl.evaluate import full_graph
from app.solvers import Objective
from app.solvers.fronts.convex import convex_front
from app.solvers.fronts.pareto import pareto_front
from tests.solvers.fronts.brute import convex_subset, same_sets

mo_gymnasium = pytest.importorskip("mo_gymnasium", reason="the extra 'gym' is not installed")
importer = pytest.importorskip("app.envs.kinds.farama.importer")


def fronts(env_id: str, gamma: float, **kwargs):
    built, _ = importer.import_env(env_id, kwargs, mo=True)
    mdp = built.mdp
    graph = full_graph(mdp, list(mdp.tasks))
    objective = Objective((1.0,) * len(mdp.tasks), mdp.goals, mdp.horizon, gamma)
    pareto = pareto_front(graph, objective, max_points=10**5, max_work=10**12)
    convex = convex_front(graph, objective, None, max_points=10**5, max_calls=10**6)
    published = [tuple(map(float, p)) for p in
                 mo_gymnasium.make(env_id, **kwargs).unwrapped.pareto_front(gamma=gamma)]
    return ([p.returns for p in pareto.points], [p.returns for p in convex.points],
            published, convex)


@pytest.mark.parametrize("gamma", [1.0, 0.99])
def test_deep_sea_treasure_concave(gamma: float) -> None:
    pareto, convex, published, _ = fronts("deep-sea-treasure-concave-v0", gamma)
    assert len(published) == 10
    assert same_sets(pareto, published)
    hull = convex_subset(published)
    assert same_sets(convex, hull)
    assert len(hull) < len(published)  # the concave part: points no linear weight reaches


@pytest.mark.parametrize("gamma", [1.0, 0.99])
def test_deep_sea_treasure_convex_variant(gamma: float) -> None:
    pareto, convex, published, _ = fronts("deep-sea-treasure-v0", gamma)
    assert same_sets(pareto, published)
    assert same_sets(convex, convex_subset(published))


@pytest.mark.parametrize("depth", [5, 6, 7])
def test_fruit_tree(depth: int) -> None:
    pareto, convex, published, front = fronts("fruit-tree-v0", 1.0, depth=depth)
    assert len(published) == 2**depth and len(published[0]) == 6  # one fruit a leaf
    assert same_sets(pareto, published)
    assert same_sets(convex, convex_subset(published))
    for point in front.points:  # each at a weight where it is optimal, over the whole front
        w = np.asarray(point.weight)
        assert float(w @ np.asarray(point.returns)) >= max(
            float(w @ np.asarray(v)) for v in published) - 1e-6  # the env pays float32
