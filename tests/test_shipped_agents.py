"""The agents shipped under agents/ are the ones that were trained and evaluated.

Every agents/<name>/ folder holds a checkpoint and, from scripts/ship_agent.py, the
deterministic actions that checkpoint gave on observations of its own rollouts. Loading
the folder here (CPU) and acting on those observations must give the same actions: the
test fails if the checkpoint is swapped, retrained or restored into another network.
"""

from __future__ import annotations

import glob
import json
import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AGENTS = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(ROOT, "agents", "*", "config.json")))


def test_agents_are_shipped():
    assert AGENTS, "no agent under agents/ (scripts/ship_agent.py ships one)"


@pytest.mark.parametrize("agent_dir", AGENTS, ids=[os.path.basename(p) for p in AGENTS])
def test_shipped_agent_reproduces_its_reference_actions(agent_dir):
    from hrp4_mjx.harness import evaluate

    err = evaluate.reference_action_error(agent_dir)
    # float32 policy on the same observations: equal up to rounding
    assert err["action"] < 1e-5 and err["p_act"] < 1e-5, err
    assert err["max_abs_reference_action"] > 1e-2, err  # not a fingerprint of zeros


@pytest.mark.parametrize("agent_dir", AGENTS, ids=[os.path.basename(p) for p in AGENTS])
def test_shipped_agent_has_its_evaluations(agent_dir):
    """The figures the docs quote for a shipped agent are stored beside it, and name it and
    the checkpoint it ships (evaluate.load_agent names an agent "<folder>@<step>")."""
    from hrp4_mjx.rl import training

    _, step = training.latest_checkpoint(agent_dir)
    evals = sorted(glob.glob(os.path.join(agent_dir, "eval", "*.json")))
    assert evals, f"{agent_dir}: no eval/*.json"
    for path in evals:
        with open(path) as f:
            m = json.load(f)
        assert m["agent"] == f"{os.path.basename(agent_dir)}@{step}", (path, m["agent"])
        assert 0 <= m["successes"] <= m["episodes"], path
