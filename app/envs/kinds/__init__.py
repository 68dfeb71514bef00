"""One module per env kind; each registers its kind with :mod:`app.envs.registry`."""
