"""qstore front --plot: the legend names what the picture shows."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest

from app.plots import render_front


@pytest.mark.parametrize("m", [2, 3, 5])
@pytest.mark.parametrize("front", ["pareto", "convex"])
def test_the_legend_lists_hollow_points_only_where_there_are_some(tmp_path, monkeypatch, m,
                                                                  front):
    # three points on a line through the simplex and one inside the hull of the others
    rng = np.random.default_rng(m)
    corners = np.eye(m) * 10.0
    inside = np.full((1, m), 10.0 / m - 1.0)
    points = corners if front == "convex" else np.vstack([corners, inside])
    points = points + rng.uniform(0, 1e-3, points.shape)
    drawn = []
    monkeypatch.setattr(render_front.plt, "close", drawn.append)
    out = render_front.front_png(points, [f"o{i}" for i in range(m)], tmp_path / "f.png", "t")
    assert out.exists()
    labels = [t.get_text() for t in drawn[0].axes[0].get_legend().get_texts()]
    hollow = ["Pareto, not in the CCS"] if front == "pareto" else []
    assert sorted(labels) == sorted(["convex coverage set", *hollow])
    plt.close(drawn[0])
