"""How well the residual observers tell a push from walking: the nominal controller's
observer residual |r| on quiet walking and at 1-tick torso pushes, for both kinds.

The robot cannot be told when it is pushed; an agent that acts only after a push needs a
detector that sees every push it should answer and little else. This runs the nominal
IS-MPC (its walk does not depend on the observer) with the observer of each KIND:
  - on the push polygon's episodes (flat, straight plan, one push of each force in 8
    directions at agent steps 40 .. 40 + PHASES - 1; force 0 is quiet walking): the
    largest |r| before the push (from agent step SKIP on) and on the push's agent step
    and the one after it, per force and direction, and whether the kind's flag (its
    default threshold and window) rose there;
  - on Sim 3 (the straight plan on 3 deg + 1 deg slopes, 50-150 N pushes): the largest |r|
    of each episode away from its pushes (not on a push's agent step or the one after it,
    and not on the last 3 agent steps of a failed episode, the fall itself), and how many
    episodes the kind's flag rose in there (false alarms).
|r| is m^2/s for the energy kind (the report's), m/s^2 for the force kind. For the force
kind, whose window is 1 tick (a flag is |r| above the threshold on any tick), the same
counts are also given at THRESHOLDS other than its default, from |r| itself.

Usage: python scripts/push_detector.py --out OUT.json [--forces 0,300,400,500] [--phases 5]
       [--sim3-episodes 64] [--kinds energy,force]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

SKIP = 2  # agent steps at an episode's start left out (the walk's first transient)
AFTER = 2  # agent steps from a push's own on that count as its answer
THRESHOLDS = (1.5, 2.0, 2.5, 3.0)  # m/s^2, the force kind's flags at each (window 1)


def push_peaks(r, flag, live, push_step, skip=SKIP, after=AFTER) -> dict:
    """r, flag (E, T, K) per tick, live (E, T), push_step (E,) the agent step of each
    episode's push (-1: none). Per episode: the largest |r| on live steps from `skip` up to
    the push (all live steps without one), the largest on the push's step and the `after`
    - 1 after it, and whether the flag rose on those."""
    r = np.where(live[..., None], np.abs(np.nan_to_num(r)), 0.0)
    flag = flag & live[..., None]
    e, t = live.shape
    steps = np.arange(t)[None, :]
    ps = np.asarray(push_step)[:, None]
    before = (steps >= skip) & ((ps < 0) | (steps < ps))
    answer = (ps >= 0) & (steps >= ps) & (steps < ps + after)
    return {"quiet_max": np.max(np.where(before[..., None], r, 0.0), axis=(1, 2)),
            "push_peak": np.max(np.where(answer[..., None], r, 0.0), axis=(1, 2)),
            "push_flagged": np.any(answer[..., None] & flag, axis=(1, 2))}


def away_from_pushes(r, flag, live, push_active, success, skip=SKIP, after=AFTER, fall=3) -> dict:
    """Sim 3's episodes: r, flag, push_active (E, T, K), live (E, T), success (E,). Per
    episode the largest |r| and any flag on the live agent steps from `skip` on that are
    neither a push's step nor within `after` - 1 after it, nor the last `fall` steps of a
    failed episode; and the largest |r| on each push's own step (the push peaks)."""
    r = np.where(live[..., None], np.abs(np.nan_to_num(r)), 0.0)
    e, t = live.shape
    pushed = np.any(push_active, axis=2)  # (E, T): a push acted on that step
    near = np.zeros_like(pushed)
    for k in range(after):
        near[:, k:] |= pushed[:, :t - k]
    length = live.sum(1)
    end = np.where(np.asarray(success) > 0, t, length - fall)[:, None]
    steps = np.arange(t)[None, :]
    quiet = live & ~near & (steps >= skip) & (steps < end)
    return {"quiet_max": np.max(np.where(quiet[..., None], r, 0.0), axis=(1, 2)),
            "quiet_flagged": np.any(quiet[..., None] & flag, axis=(1, 2)),
            "push_peaks": r.max(axis=2)[pushed & live]}


def _stats(x) -> dict:
    x = np.asarray(x, float)
    if not x.size:
        return {"n": 0}
    return {"n": int(x.size), "min": float(x.min()), "median": float(np.median(x)),
            "p90": float(np.percentile(x, 90)), "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def _above(x) -> dict:
    """How many of x exceed each of THRESHOLDS (a window-1 flag at that threshold)."""
    return {f"{t:g}": int((np.asarray(x) > t).sum()) for t in THRESHOLDS}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--forces", default="0,300,400,500")
    p.add_argument("--phases", type=int, default=5)
    p.add_argument("--sim3-episodes", type=int, default=64)
    p.add_argument("--kinds", default="energy,force")
    args = p.parse_args(argv)
    kinds = args.kinds.split(",")
    if any(k not in ("energy", "force") for k in kinds):
        p.error(f"--kinds {args.kinds!r}: each must be energy or force")
    forces = [float(f) for f in args.forces.split(",")]
    if args.phases < 1 or args.sim3_episodes < 1:
        p.error("--phases and --sim3-episodes must be >= 1")
    from hrp4_mjx.harness import evaluate  # jax and the simulator only once the flags are checked

    agent = evaluate.nominal_agent("approach3_timing")
    grid = evaluate.push_sweep_grid(forces, args.phases, 8, phases=args.phases)
    # each episode's force and direction from the grid's points (the float32 force vectors'
    # norms are not exactly the grid's forces)
    force = np.repeat([f for _, f in grid.points], grid.episodes_per_point)
    direction = np.repeat([round(np.degrees(a)) for a, _ in grid.points], grid.episodes_per_point)
    push_step = np.where(force > 0, grid.forced_push.step, -1)
    out = {"forces": forces, "phases": args.phases, "skip_agent_steps": SKIP, "answer_agent_steps": AFTER,
           "sim3_episodes": args.sim3_episodes, "kinds": {}}
    for kind in kinds:
        cfg = evaluate.sweep_env_config(agent, "straight", residual_kind=kind)
        res = evaluate.run_episodes(cfg, agent, grid.episodes, record=grid.episodes,
                                    forced_push=grid.forced_push)
        tr = res["trace"]
        pk = push_peaks(tr["residual"], tr["residual_flag"], tr["live"].astype(bool), push_step)
        rc = cfg.residual
        row = {"unit": "m/s^2" if kind == "force" else "m^2/s",
               "threshold": rc.force_threshold if kind == "force" else rc.residual_threshold,
               "window_ticks": rc.force_window if kind == "force" else rc.residual_window,
               "flat_straight": {"quiet_max": _stats(pk["quiet_max"]), "by_force": []}}
        window1 = kind == "force" and rc.force_window == 1
        for f in forces:
            if f == 0:
                continue
            m = force == f
            row["flat_straight"]["by_force"].append({
                "force_n": f, "push_peak": _stats(pk["push_peak"][m]),
                "push_peak_min_by_direction": {f"{d:g}": float(pk["push_peak"][m & (direction == d)].min())
                                               for d in sorted(set(direction[m].tolist()))},
                "flagged": int(pk["push_flagged"][m].sum()), "pushes": int(m.sum()),
                **({"flagged_at": _above(pk["push_peak"][m])} if window1 else {})})
        scfg = evaluate.scenario_env_config(agent, "sim3", residual_kind=kind)
        sres = evaluate.run_episodes(scfg, agent, args.sim3_episodes, record=args.sim3_episodes)
        st = sres["trace"]
        aw = away_from_pushes(st["residual"], st["residual_flag"], st["live"].astype(bool), st["push_active"],
                              sres["success"])
        row["sim3"] = {"quiet_max": _stats(aw["quiet_max"]), "push_peaks": _stats(aw["push_peaks"]),
                       "episodes_flagged_away_from_pushes": int(aw["quiet_flagged"].sum()),
                       "episodes": args.sim3_episodes, "nominal_successes": int((sres["success"] > 0).sum())}
        if window1:
            row["flat_straight"]["quiet_flagged_at"] = _above(pk["quiet_max"])
            row["sim3"]["episodes_flagged_away_from_pushes_at"] = _above(aw["quiet_max"])
            row["sim3"]["push_peaks_flagged_at"] = _above(aw["push_peaks"])
        out["kinds"][kind] = row
        fs = row["flat_straight"]
        print(f"{kind}: quiet max {fs['quiet_max']['max']:.4g}; " + ", ".join(
            f"{b['force_n']:g} N peak min {b['push_peak']['min']:.4g} flagged {b['flagged']}/{b['pushes']}"
            for b in fs["by_force"]) + f"; Sim 3 quiet max p99 {row['sim3']['quiet_max']['p99']:.4g}, "
            f"false alarms in {row['sim3']['episodes_flagged_away_from_pushes']}/{args.sim3_episodes}")
    out["device"] = str(__import__("jax").devices()[0].device_kind)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
