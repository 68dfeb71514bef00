"""Stable-Baselines3's DQN learns CliffWalking inside ``RecordEdges``; qstore composes the
shortest safe path from what the DQN explored, whether or not the DQN has learned it yet.

    qstore serve &                       # or any server
    python examples/sb3_cliffwalking.py --server http://127.0.0.1:8000 --timesteps 20000

Needs the extras ``deep`` and ``gym`` (``pip install -e ".[deep,gym]"``).
"""

from __future__ import annotations

import argparse

import gymnasium
import torch
from stable_baselines3 import DQN

from app.contract.envs import EnvCreate
from app.contract.models import ModelCreate
from app.sdk.client import Client, path_moves
from app.sdk.recording import RecordEdges

ENV_ID = "CliffWalking-v1"
MAX_STEPS = 200
"""CliffWalking has no time limit of its own: an episode of the DQN ends after this many."""


def greedy_return(agent: DQN) -> tuple[float, bool]:
    """The DQN's own greedy policy, played once: its return and whether it reached the goal."""
    env = gymnasium.make(ENV_ID, max_episode_steps=MAX_STEPS)
    obs, _ = env.reset(seed=0)
    total, done, terminated = 0.0, False, False
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(int(action))
        total += float(reward)
        done = terminated or truncated
    return total, terminated


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--server", default="http://127.0.0.1:8000", help="the qstore server")
    parser.add_argument("--env", default="cliff", help="the name to register the env under")
    parser.add_argument("--timesteps", type=int, default=20_000, help="DQN training steps")
    parser.add_argument("--seed", type=int, default=0, help="seed of the DQN")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)  # a small network: more threads only contend

    with Client(args.server) as client:
        # the env's own dynamics, from its P table
        client.ensure_env(EnvCreate(name=args.env, kind="gymnasium", params={"id": ENV_ID}))
        model = client.create_model(args.env, ModelCreate(
            task="reward", algorithm="dqn", gamma=0.99, seed=args.seed))

        env = RecordEdges(gymnasium.make(ENV_ID, max_episode_steps=MAX_STEPS), client,
                          model["id"])
        agent = DQN("MlpPolicy", env, seed=args.seed, learning_starts=500,
                    exploration_fraction=0.5, verbose=0)
        agent.learn(total_timesteps=args.timesteps)
        env.close()  # sends the last edges and seals the model
        print(f"model {model['id']}: {len(env.edges)} edges from {env.steps} DQN steps")

        dqn_return, dqn_goal = greedy_return(agent)
        result = client.compose({"env": args.env, "terms": [{"model": model["id"]}]})
        print(f"the DQN's greedy policy: return {dqn_return:.0f}, reached the goal: {dqn_goal}")
        print(f"composed by qstore from its edges: return {result['return']:.0f}, reached the "
              f"goal: {result['reached_goal']}")
        print(f"  {path_moves(result)}")


if __name__ == "__main__":
    main()
