"""An answer's size, bounded by ``QSTORE_MAX_RESPONSE_BYTES`` before it is serialized.

A 178 KB batch of 10 000 weight vectors answered 569 MB: every vector's path, step by step,
held in memory whole while it was written. The solutions say how many steps and policy rows
the answer will have before any JSON is made; each costs at least the bytes of its smallest
JSON (one-digit ids, no names, no observations), so a floor of the answer's size is known
first, and an answer whose floor is past the cap is refused then. What is made after is
counted as it is made (:class:`Budget`), so an answer above its floor is refused when it
crosses the cap, not after it is whole.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import orjson

from app.contract.compose import PathStep, PolicyStep
from app.contract.fronts import FrontStep
from app.service.errors import Invalid

STEP_BYTES = len(orjson.dumps(PathStep(state=0, action=0, action_name=None, next_state=0,
                                       reward=0.0).model_dump())) + 1
"""The least a path step costs (with the comma that separates it from the next)."""
POLICY_ROW_BYTES = len(orjson.dumps(PolicyStep(state=0, steps_left=None, action=0)
                                    .model_dump())) + 1
FRONT_STEP_BYTES = len(orjson.dumps(FrontStep(state=0, action=0, action_name=None,
                                              next_state=0, rewards=[]).model_dump())) + 1
REWARD_BYTES = 4
"""The least one more reward of a front step costs (``0.0,``)."""


@dataclass
class Budget:
    """The bytes of one answer against the cap: its floor first, then what is made."""

    cap: int
    items: int
    """How many results (paths, points) the request asked for."""
    what: str
    """What they are, for the refusal (``"weight vectors"``, ``"points"``)."""
    fewer: str
    """How to ask for a smaller answer."""
    used: int = field(default=0)
    made: int = field(default=0)

    def _refuse(self, done: int, size: int, measured: str) -> Invalid:
        per_item = max(size // max(done, 1), 1)
        fit = self.cap // per_item
        some = "" if done >= self.items else f"the first {done} of "
        return Invalid(
            f"{some}the answer's {self.items} {self.what} take {measured} {size} bytes (about "
            f"{per_item} bytes each), over this server's limit of {self.cap} bytes an answer "
            f"(QSTORE_MAX_RESPONSE_BYTES): {self.fewer.format(fit=fit)}",
            limit="max_response_bytes", bytes=size, fits=fit)

    def floor(self, done: int, steps: int = 0, policy_rows: int = 0, front_steps: int = 0,
              rewards: int = 0) -> None:
        """Refuse an answer whose least size is past the cap, before any of it is made: the
        first ``done`` results have these many steps and rows in all (a batch is checked
        between chunks of its solves; the solutions' arrays held meanwhile are smaller)."""
        least = (steps * STEP_BYTES + policy_rows * POLICY_ROW_BYTES
                 + front_steps * FRONT_STEP_BYTES + rewards * REWARD_BYTES)
        if least > self.cap:
            raise self._refuse(done, least, "at least")

    def spend(self, n_bytes: int) -> None:
        """Count one result's bytes as it is made; refuse once the answer is past the cap."""
        self.used += n_bytes
        self.made += 1
        if self.used > self.cap:
            raise self._refuse(self.made, self.used, "more than")
