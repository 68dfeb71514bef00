"""The RL core: environments, tabular agents, the edge recorder, evaluation. No service code."""
