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

With --observer KIND, the window opens on the residual observer's flag instead of the env's
push: the copy's config gates the agent by the observer (residual_gate, residual_kind KIND,
residual_hold N; no act_after_push_window), so it acts on the N agent steps after a step in
which the observer flagged. That needs nothing the robot cannot measure (the CoM state and
the ZMP from the contact forces): a deployable copy (config.json records the kind under
`observer_window`).

With --anti-collision, the copy keeps the next footstep out of a box around the support
foot (the env's anti_collision projection, Sim 5's): a wider bound moves the footsteps
further, into the other foot as well.

Usage: python scripts/window_agent.py SOURCE_FOLDER OUT_FOLDER N [BOUND] [--observer energy|force]
       [--anti-collision]
"""

from __future__ import annotations

import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from mirror_agent import copy_agent  # noqa: E402  (the same copy, another config edit)


def window_agent(source: str, out: str, window: int, action_bound: float | None = None,
                 observer: str | None = None, anti_collision: bool = False) -> str:
    """Write OUT as SOURCE with act_after_push_window = window (with observer, the residual
    gate of that kind held for window steps instead), action_bound, if given, and the
    anti-collision projection on, if asked; returns out."""
    from hrp4_mjx.rl.env_config import env_config_from_dict

    def edit(saved):
        action = saved["env"].setdefault("action", {})
        if observer is None:
            action["act_after_push_window"] = window
        else:
            action["act_after_push_window"] = 0
            saved["env"].setdefault("residual", {}).update(residual_gate=True, residual_kind=observer,
                                                           residual_hold=window)
            saved["observer_window"] = observer
        if anti_collision:
            action["anti_collision"] = True
        if action_bound is not None:
            saved["action_bound_from"] = env_config_from_dict(saved["env"]).action.action_bound
            action["action_bound"] = action_bound
        try:
            checked = env_config_from_dict(saved["env"])  # the env's own check names a bad value
        except (TypeError, ValueError) as e:
            bound = "" if action_bound is None else f", bound {action_bound!r}"
            kind = "" if observer is None else f", observer {observer!r}"
            raise SystemExit(f"window {window!r}{bound}{kind}: {e}") from None
        if observer is not None:  # every observer setting written out, defaults included
            saved["env"]["residual"] = dataclasses.asdict(checked.residual)

    return copy_agent(source, out, edit, "windowed_from")


def main(argv: list[str]) -> str:
    argv = list(argv)
    anti_collision = "--anti-collision" in argv
    argv = [a for a in argv if a != "--anti-collision"]
    observer = None
    if "--observer" in argv:
        i = argv.index("--observer")
        if i + 1 >= len(argv):
            raise SystemExit("--observer needs a kind: energy or force")
        observer = argv[i + 1]
        del argv[i:i + 2]
    if len(argv) not in (3, 4):
        raise SystemExit(__doc__)
    try:
        n = int(argv[2])
    except ValueError:
        raise SystemExit(f"N must be an int, got {argv[2]!r}") from None
    if observer is not None and n < 1:
        raise SystemExit(f"N must be >= 1 with --observer (the steps the gate stays open), got {n}")
    bound = None
    if len(argv) == 4:
        try:
            bound = float(argv[3])
        except ValueError:
            raise SystemExit(f"BOUND must be a number, got {argv[3]!r}") from None
    return window_agent(argv[0], argv[1], n, bound, observer, anti_collision)


if __name__ == "__main__":
    print(main(sys.argv[1:]))
