"""qstore: a model store for reinforcement learning."""
