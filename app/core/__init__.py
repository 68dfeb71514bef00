"""The numeric core: MDPs, the graph builds (deterministic, stochastic) and their
compiled kernels."""
