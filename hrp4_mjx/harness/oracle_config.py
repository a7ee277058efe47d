"""Budget and strategy of the footstep-search oracle (hrp4_mjx/harness/oracle.py): a plain
dataclass, importable without jax (the CLI builds its flags from it)."""

from __future__ import annotations

import dataclasses

from hrp4_mjx.control.validation import int_at_least, one_of, optional, positive, validate

STRATEGIES = ("smooth", "window", "iid")  # the first is the default (measured: oracle.py)
SIGMAS = (0.25, 0.5, 1.0)  # perturbation scales (normalised action units), one per candidate


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """Budget and strategy of the search (see the module docstring)."""

    candidates: int = 64  # sequences per searched episode per round (round 0: one is zero)
    rounds: int = 4
    strategy: str = "smooth"
    window: int = 20  # "window": agent steps perturbed before the best candidate's failure
    knot_every: int = 5  # agent steps between the knots of a perturbation
    batch: int = 4096  # envs per simulator call (bounds the memory)
    seed: int = 0  # the search's own randomness (not the episodes')
    # wall-clock budget, s: no round starts after it (the round in progress finishes and
    # the results are written); None: no budget
    max_s: float | None = None

    def __post_init__(self):
        validate(self, _SEARCH_RULES)


_SEARCH_RULES = {
    **{name: int_at_least(1) for name in ("candidates", "rounds", "window", "knot_every", "batch")},
    "max_s": optional(positive, "no budget"),
    "strategy": one_of(STRATEGIES),
}
