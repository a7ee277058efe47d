"""Can ANY footstep displacement change how a Sim 3 episode ends? (CPU, a few minutes.)

Runs the same `sim3` episodes (same seeds: same pushes) under policies that act very
differently: none (nominal), the largest displacement towards +y / -y / +x / -x at every
agent step, and uniformly random actions. If the episodes end at the same agent step for
the same reason whatever the policy, no footstep policy can change the outcome. The
record also gives the tick at which the first footstep an action can move enters the
IS-MPC's preview: the ZMP centre starts towards footstep 2 (the first displaced one in
step 0, displacement.first_displaced_index) in step 1's double support, tick
initial_ds + ss, so it enters the preview at initial_ds + ss - horizon (the plan's first
step is an initial double support of ControllerConfig.first_step_ticks). With the seed
code's timing that tick is 30, before the failure, and the outcome is still unchanged
(docs/sim3_learnability.md).

Usage: python scripts/sim3_action_effect.py [episodes] [out.json]
           [ss,ds,horizon[,admm_iters[,initial_ds]]] [keep-walking]
The third argument replaces the controller's step timing and preview (DESIGN: 70,30,100;
the seed code: 40,30,150) for this experiment only; a longer preview needs more ADMM
iterations (at 250 ticks the default 50 leave the first tick's dual residual above tolerance:
report section 4.3 claims a 250-tick preview lets every approach finish Sim 3; 70,30,250,200
tests it). initial_ds replaces the initial double support (default 2 (ss + ds)). An empty
timing keeps DESIGN's. keep-walking: an IS-MPC failure does not end the episode
(EnvConfig.terminate_on_mpc_failure = False): the walk goes on with the ADMM's best
iterate until the physics ends it (a fall, an infeasible ID, a collision) or the plan does.
"""

from __future__ import annotations

import json
import sys

import jax
import jax.numpy as jnp

from hrp4_mjx import controller, evaluate
from hrp4_mjx.robot import load_robot


def constant_agent(base: evaluate.Agent, name: str, action) -> evaluate.Agent:
    a = jnp.asarray(action, jnp.float32)
    return evaluate.Agent(name=name, env_cfg=base.env_cfg,
                          act=lambda obs, key: jnp.broadcast_to(a, obs.shape[:-1] + a.shape))


def random_agent(base: evaluate.Agent) -> evaluate.Agent:
    return evaluate.Agent(name="random", env_cfg=base.env_cfg,
                          act=lambda obs, key: jax.random.uniform(key, obs.shape[:-1] + (3,), minval=-1.0,
                                                                  maxval=1.0))


def use_timing(ss: int, ds: int, horizon: int, admm_iters: int | None = None,
               initial_ds: int | None = None) -> None:
    """Every controller built from here on uses this step timing and preview."""
    base = controller.default_controller_config
    extra = {} if admm_iters is None else {"mpc_admm_iters": admm_iters}
    extra.update({} if initial_ds is None else {"initial_ds_ticks": initial_ds})

    def patched(robot, **overrides):
        return base(robot, **{"ss_ticks": ss, "ds_ticks": ds, "horizon": horizon, **extra, **overrides})
    controller.default_controller_config = patched


def main(episodes: int = 64, out: str = "docs/eval/sim3_action_effect.json", timing: str = "",
         mode: str = "") -> None:
    if mode not in ("", "keep-walking"):
        raise ValueError(f"unknown mode {mode!r}; the only one is keep-walking")
    overrides = {"terminate_on_mpc_failure": False} if mode == "keep-walking" else {}
    if timing:
        use_timing(*(int(v) for v in timing.split(",")))
    nominal = evaluate.nominal_agent("approach3")
    agents = [nominal] + [constant_agent(nominal, n, a) for n, a in
                          (("max +y", (0, 1, 0)), ("max -y", (0, -1, 0)), ("max +x", (1, 0, 0)),
                           ("max -x", (-1, 0, 0)))] + [random_agent(nominal)]
    ccfg = controller.default_controller_config(load_robot())
    first_ds = ccfg.first_step_ticks
    result = {"episodes": episodes, "ss_ticks": ccfg.ss_ticks, "ds_ticks": ccfg.ds_ticks,
              "horizon_ticks": ccfg.horizon, "mpc_admm_iters": ccfg.mpc_admm_iters,
              "initial_double_support_ticks": first_ds,
              "first_movable_footstep_enters_preview_at_tick": first_ds + ccfg.ss_ticks - ccfg.horizon,
              "ticks_per_agent_step": nominal.env_cfg.ticks_per_step,
              "terminate_on_mpc_failure": not overrides, "policies": {}}
    steps0 = None
    for agent in agents:
        metrics, res = evaluate.run_scenario(agent, "sim3", episodes, seed=0, record=0, **overrides)
        steps = res["steps"].astype(int)
        steps0 = steps if steps0 is None else steps0
        result["policies"][agent.name] = {
            "success_rate": metrics["success_rate"], "falls_by_reason": metrics["falls_by_reason"],
            "agent_steps_mean": float(steps.mean()), "agent_steps_max": int(steps.max()),
            "episodes_ending_at_the_same_step_as_nominal": int((steps == steps0).sum()),
            "interventions_per_episode": metrics["interventions_per_episode"]}
        print(agent.name, json.dumps(result["policies"][agent.name]), flush=True)
    with open(out, "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main(*(int(sys.argv[1]),) if len(sys.argv) > 1 else (), *sys.argv[2:5])
