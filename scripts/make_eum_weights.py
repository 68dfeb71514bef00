"""Write app/solvers/fronts/data/eum_weights.json: the weights morl-baselines EUM averages
over (``equally_spaced_weights(dim, 50)``: pymoo's Riesz s-energy reference directions, seed
42) for 2–8 objectives. pymoo takes tens of seconds to compute each set, so qstore ships them;
`pip install -e ".[fronts]"` then `python scripts/make_eum_weights.py` writes them again."""

from __future__ import annotations

import json
from pathlib import Path

from pymoo.util.ref_dirs import get_reference_directions

N_WEIGHTS = 50
SEED = 42
OUT = (Path(__file__).resolve().parent.parent / "app" / "solvers" / "fronts" / "data"
       / "eum_weights.json")


def main() -> None:
    sets = {str(dim): get_reference_directions("energy", dim, N_WEIGHTS, seed=SEED).tolist()
            for dim in range(2, 9)}
    OUT.write_text(json.dumps({"n": N_WEIGHTS, "seed": SEED, "method": "energy",
                               "weights": sets}))
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
