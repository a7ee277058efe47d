"""Budget and strategy of the footstep-search oracle (hrp4_mjx/oracle.py): a plain
dataclass, importable without jax (the CLI builds its flags from it)."""

from __future__ import annotations

import dataclasses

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
        for name in ("candidates", "rounds", "window", "knot_every", "batch"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        v = self.max_s
        if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0):
            raise ValueError(f"max_s must be None or a number of seconds > 0, got {self.max_s!r}")
        if self.strategy not in STRATEGIES:
            raise ValueError(f"unknown search strategy {self.strategy!r}; choose one of {list(STRATEGIES)}")
