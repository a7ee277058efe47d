"""Is there headroom on Sim 1 for ANY footstep policy? A hand-written capture-point rule.

The trained agents do not beat the nominal controller on `sim1` (flat, 50-150 N pushes of
0.1 s). This asks whether a simple, untrained footstep rule can, under either failure
definition of the environment:
- terminate (the default): an episode ends at the first tick the IS-MPC's ADMM residual
  flags an infeasible QP;
- keep-walking (EnvConfig.terminate_on_mpc_failure = False): the walk goes on with the
  ADMM's best iterate until the physics ends it (fall, infeasible ID, collision).

The rule displaces the remaining footsteps (approach 3's action, support-foot frame)
towards where the push sends the CoM: delta_xy = gain (v_xy - v_ref_xy) / eta, clipped to
the action bound (0.02 m per agent step), the capture point's offset from where the
nominal walk would put it. The same seeds, so the same pushes, for every policy.

Usage: python scripts/sim1_capture_heuristic.py [episodes] [out.json] [gains, e.g. 1,3]
           [action_bound] [KEY=VALUE ...]
The fourth argument replaces EnvConfig.action_bound (DESIGN: 0.02 m per agent step) for
the rule's runs (the nominal runs do not act), to test whether the bound is what limits it
("" keeps it). Further KEY=VALUE arguments override EnvConfig fields of the scenario for
every run, nominal included (e.g. push_ticks=3: shorter pushes, where the nominal
controller survives more often; values are parsed as Python literals).
"""

from __future__ import annotations

import ast
import dataclasses
import json
import sys

import jax.numpy as jnp

from hrp4_mjx import controller, evaluate
from hrp4_mjx.robot import load_robot

# observation layout (env._observe, eq. 5, frame_stack 1): com_vel at 6:9, v_ref at 12:15; the rule reads x, y
COM_VEL, V_REF = slice(6, 8), slice(12, 14)


def capture_agent(base: evaluate.Agent, gain: float, eta: float) -> evaluate.Agent:
    bound = base.env_cfg.action_bound

    def act(obs, key):
        dxy = gain * (obs[..., COM_VEL] - obs[..., V_REF]) / eta
        dxy = jnp.clip(dxy, -bound, bound)
        return jnp.concatenate([dxy, jnp.zeros_like(dxy[..., :1])], axis=-1)
    return evaluate.Agent(name=f"capture gain {gain:g}", env_cfg=base.env_cfg, act=act)


def main(episodes: int = 64, out: str = "docs/eval/sim1_capture_heuristic.json", gains: str = "1,3",
         action_bound: str = "", *env_overrides: str) -> None:
    scenario_overrides = {}
    for kv in env_overrides:
        key, sep, value = kv.partition("=")
        if not sep or not key:
            raise ValueError(f"env override {kv!r}: expected KEY=VALUE")
        try:
            scenario_overrides[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError) as e:
            raise ValueError(f"env override {kv!r}: {value!r} is not a Python literal") from e
    ccfg = controller.default_controller_config(load_robot())
    eta = ccfg.eta
    nominal = evaluate.nominal_agent("approach3")
    if nominal.env_cfg.frame_stack != 1:
        raise ValueError(f"frame_stack = {nominal.env_cfg.frame_stack}: the rule reads one frame")
    rule_base = nominal
    if action_bound:
        rule_base = dataclasses.replace(nominal, env_cfg=dataclasses.replace(nominal.env_cfg,
                                                                               action_bound=float(action_bound)))
    agents = [nominal] + [capture_agent(rule_base, float(g), eta) for g in gains.split(",")]
    result = {"episodes": episodes, "scenario": "sim1", "eta": eta,
              "action_bound": rule_base.env_cfg.action_bound, "env_overrides": scenario_overrides,
              "modes": {}}
    for mode, mode_overrides in (("terminate", {}), ("keep-walking", {"terminate_on_mpc_failure": False})):
        overrides = {**scenario_overrides, **mode_overrides}
        rows = result["modes"][mode] = {}
        for agent in agents:
            # the rule's action_bound reaches the env through the agent's own env_cfg
            # (evaluate.AGENT_FIELDS)
            metrics, _ = evaluate.run_scenario(agent, "sim1", episodes, seed=0, record=0, **overrides)
            rows[agent.name] = {
                "success_rate": metrics["success_rate"], "success_rate_ci95": metrics["success_rate_ci95"],
                "falls_by_reason": metrics["falls_by_reason"],
                "agent_steps_per_episode": metrics["agent_steps_per_episode"],
                "footstep_deviation_m": metrics["footstep_deviation_m"],
                "interventions_per_episode": metrics["interventions_per_episode"]}
            print(mode, agent.name, json.dumps(rows[agent.name]), flush=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main(*(int(sys.argv[1]),) if len(sys.argv) > 1 else (), *sys.argv[2:])
