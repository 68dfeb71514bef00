"""What :mod:`app.solvers.fronts` imports by its former home: the stochastic machinery now lives
in :mod:`app.solvers.policy_table` and exact's version for a stochastic model in
:mod:`app.solvers.exact`. Nothing else imports this module; it goes once the fronts import
those two directly."""

from app.solvers.exact import exact_stochastic_many
from app.solvers.policy_table import answer, follow

__all__ = ["answer", "exact_stochastic_many", "follow"]
