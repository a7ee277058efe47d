"""A trained agent that acts only on the N agent steps after the one a push began in, without
training: a copy of its run or agent folder (config and checkpoints; not its evaluations)
whose config.json sets the env's `act_after_push_window` to N (privileged: the env knows
when it pushes; docs/environment.md). Every command that loads the copy walks the nominal
plan until a push and lets the agent answer it for N steps: the agent's head measured from
nominal's walk. The parameters are the source's; config.json records the source under
`windowed_from`.

With BOUND, the copy's per-step displacement bound (`action_bound`, m and rad per agent
step) is BOUND instead of the source's: the same normalised actions then move the plan
BOUND / source bound times as far, a policy in a wider action space without training in it
(config.json records the source's bound under `action_bound_from`).

Usage: python scripts/window_agent.py SOURCE_FOLDER OUT_FOLDER N [BOUND]
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mirror_agent import copy_agent  # noqa: E402  (the same copy, another config edit)


def window_agent(source: str, out: str, window: int, action_bound: float | None = None) -> str:
    """Write OUT as SOURCE with act_after_push_window = window (and action_bound, if
    given); returns out."""
    from hrp4_mjx.rl.env_config import env_config_from_dict

    def edit(saved):
        action = saved["env"].setdefault("action", {})
        action["act_after_push_window"] = window
        if action_bound is not None:
            saved["action_bound_from"] = env_config_from_dict(saved["env"]).action.action_bound
            action["action_bound"] = action_bound
        try:
            env_config_from_dict(saved["env"])  # the env's own check names a bad value
        except (TypeError, ValueError) as e:
            bound = "" if action_bound is None else f", bound {action_bound!r}"
            raise SystemExit(f"window {window!r}{bound}: {e}") from None

    return copy_agent(source, out, edit, "windowed_from")


if __name__ == "__main__":
    if len(sys.argv) not in (4, 5):
        raise SystemExit(__doc__)
    try:
        n = int(sys.argv[3])
    except ValueError:
        raise SystemExit(f"N must be an int, got {sys.argv[3]!r}") from None
    bound = None
    if len(sys.argv) == 5:
        try:
            bound = float(sys.argv[4])
        except ValueError:
            raise SystemExit(f"BOUND must be a number, got {sys.argv[4]!r}") from None
    print(window_agent(sys.argv[1], sys.argv[2], n, bound))
