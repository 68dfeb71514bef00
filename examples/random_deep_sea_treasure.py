"""A random agent explores Deep Sea Treasure; qstore composes the treasure–time trade-off.

The agent is MO-Gymnasium's own env stepped with uniform actions inside ``RecordEdges``, which
streams every transition it sees — with its vector reward ``[treasure, time]`` — into one
model. Then, without any training, qstore composes a policy for each weighting of the two
components and prints it.

    qstore serve &                       # or any server
    python examples/random_deep_sea_treasure.py --server http://127.0.0.1:8000
"""

from __future__ import annotations

import argparse

import mo_gymnasium

from app.contract.envs import EnvCreate
from app.contract.models import ModelCreate
from app.sdk.client import Client, path_moves
from app.sdk.recording import RecordEdges

ENV_ID = "deep-sea-treasure-v0"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", default="http://127.0.0.1:8000", help="the qstore server")
    parser.add_argument("--env", default="dst", help="the name to register the env under")
    parser.add_argument("--episodes", type=int, default=5000, help="random episodes to record")
    parser.add_argument("--seed", type=int, default=0, help="seed of the env and the agent")
    args = parser.parse_args(argv)

    with Client(args.server) as client:
        # the env's own dynamics, imported by id
        env = client.ensure_env(EnvCreate(name=args.env, kind="mo-gymnasium",
                                          params={"id": ENV_ID}))
        model = client.create_model(args.env, ModelCreate(
            task="explore", algorithm="external", gamma=1.0, seed=args.seed,
            components=env["reward_names"]))

        # a cleanrl-style loop: the agent knows nothing of qstore
        recorded = RecordEdges(mo_gymnasium.make(ENV_ID), client, model["id"])
        recorded.action_space.seed(args.seed)
        for episode in range(args.episodes):
            recorded.reset(seed=args.seed if episode == 0 else None)
            done = False
            while not done:
                _, _, terminated, truncated, _ = recorded.step(recorded.action_space.sample())
                done = terminated or truncated
        recorded.close()  # sends the last edges and seals the model
        print(f"model {model['id']}: {len(recorded.edges)} edges from {recorded.steps} steps "
              f"of {args.episodes} random episodes")

        print(f"{'w_treasure':>10}  {'treasure':>8}  {'time':>5}  path")
        for w in (1.0, 0.5, 0.3, 0.1, 0.05):
            result = client.compose({"env": args.env, "terms": [
                {"model": model["id"], "component": "treasure", "weight": w},
                {"model": model["id"], "component": "time", "weight": 1.0 - w}]})
            treasure, time = (t["return"] for t in result["term_returns"])
            print(f"{w:>10}  {treasure:>8.1f}  {time:>5.0f}  {path_moves(result)}")


if __name__ == "__main__":
    main()
