"""Fronts over the stored graph: the Pareto front, the convex coverage set, their metrics."""
