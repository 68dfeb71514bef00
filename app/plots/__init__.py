"""Pictures of runs: line charts, the grid with a path drawn, fronts."""
