"""Training: the tabular agents, DQN, the edge recorder, one Gymnasium env over any model,
evaluation and expected returns. No service code."""
