"""Evaluation reports: a scenario's metrics and plots, the comparison table and index page
over many agents and scenarios, and the pushes of a recorded trace (for the renderer).
`python -m eval scenario | report | render` are thin shims over these."""

from __future__ import annotations

import json
import os


def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f, indent=2)


def save_sweeps(out: str, kind: str, sweeps: list, title: str) -> str:
    """sweep_<kind>.json and its polygon plot sweep_<kind>.png in out; returns the plot's name."""
    from hrp4_mjx.harness import plots

    write_json(os.path.join(out, f"sweep_{kind}.json"), sweeps)
    plots.plot_sweep_polygon(os.path.join(out, f"sweep_{kind}.png"), sweeps, title=title)
    return f"sweep_{kind}.png"


def scenario_outputs(agent, scenario, episodes, out, seed=0, residual_gate=None, record=1, log=None,
                     **overrides):
    """Runs a scenario and writes metrics.json + the report's plots into `out`; `overrides`
    (EnvConfig flat keys, e.g. residual_threshold) apply on top of the scenario's."""
    from hrp4_mjx.harness import evaluate, plots

    os.makedirs(out, exist_ok=True)
    metrics, res = evaluate.run_scenario(agent, scenario, episodes, seed=seed, record=record,
                                         residual_gate=residual_gate, log=log, **overrides)
    write_json(os.path.join(out, "metrics.json"), metrics)
    title = f"{scenario}, {agent.name}, episode 0 ({'success' if res['success'][0] else 'failed'})"
    plots.plot_scenario_footsteps(os.path.join(out, "footsteps.png"), res, 0, title=title,
                                  sole_size=res["env"].ctrl.robot.sole_size)
    dt_step = res["env"].cfg.action.ticks_per_step * res["env"].ctrl.cfg.dt_s
    plots.plot_time_series(os.path.join(out, "time_series.png"), res, 0, dt_step=dt_step,
                           threshold=res["env"].cfg.residual.residual_threshold, title=title)
    return metrics, res


def pushes_from_trace(tr: dict, episode: int, ticks_per_step: int) -> list:
    """Pushes of a recorded episode as render.py's dicts (start/end tick, point, force)."""
    import numpy as np

    live = tr["live"][episode].astype(bool)
    active = tr["push_active"][episode][live].reshape(-1)
    pushes, t = [], 0
    while t < len(active):
        if active[t]:
            end = t
            while end < len(active) and active[end]:
                end += 1
            k = t // ticks_per_step
            pushes.append({"start": t, "end": end, "point": np.asarray(tr["push_point"][episode][live][k]),
                           "force": np.asarray(tr["push_force"][episode][live][k])})
            t = end
        else:
            t += 1
    return pushes


def collect_report(out: str):
    """(rows, sections, sweeps) from the metrics.json and sweep_<kind>.json files under out:
    sections as (folder relative to out, metrics), in scenario order then agent name."""
    from hrp4_mjx.harness.scenarios import SCENARIOS

    if not os.path.isdir(out):
        raise ValueError(f"--collect: {out!r} is not a folder")
    order = {name: i for i, name in enumerate(SCENARIOS)}
    found, sweep_lists = [], {"slope": {}, "push": {}}
    out = os.path.normpath(out)
    for root, _, files in sorted(os.walk(out)):
        rel = os.path.relpath(root, out)
        if "metrics.json" in files:
            with open(os.path.join(root, "metrics.json")) as f:
                found.append((rel, json.load(f)))
        for kind in sweep_lists:
            # out's own sweep_<kind>.json is this function's merged output: never an input
            if root != out and f"sweep_{kind}.json" in files:
                with open(os.path.join(root, f"sweep_{kind}.json")) as f:
                    for sw in json.load(f):  # one entry per agent; the first found wins
                        sweep_lists[kind].setdefault(sw["agent"], sw)
    if not found:
        raise ValueError(f"--collect: no metrics.json under {out!r}")
    sweeps = {}
    for kind, by_agent in sweep_lists.items():
        if not by_agent:
            continue
        merged = sorted(by_agent.values(), key=lambda sw: (sw["agent"] != "nominal", sw["agent"]))
        per_point = "/".join(str(n) for n in sorted({sw["episodes_per_point"] for sw in merged}))
        sweeps[kind] = save_sweeps(out, kind, merged, f"maximum {kind}, {per_point} episodes per point")
    found.sort(key=lambda t: (order.get(t[1].get("scenario"), len(order)), t[1].get("residual_gate", False),
                              t[1].get("agent", ""), t[0]))
    return [m for _, m in found], found, sweeps


def write_report(out: str, rows: list, sections: list, sweeps: dict) -> str:
    """table.json, table.md and index.html in out; sweeps maps a kind to its figure's path
    relative to out. Returns the markdown table."""
    write_json(os.path.join(out, "table.json"), rows)
    lines = ["| scenario | agent | episodes | success | 95% CI "
             "| failed (main reason; an episode can end for two) "
             "| footstep dev. mean / max (m) | CoM vel. err. (m/s) | interventions / episode | device |",
             "|---|---|---:|---:|---|---|---|---:|---:|---|"]
    for m in rows:
        falls = {k: v for k, v in m["falls_by_reason"].items() if v}
        main = max(falls, key=falls.get) if falls else "-"
        lo, hi = m["success_rate_ci95"]
        agent = m["agent"] + (" (residual-gated)" if m.get("residual_gate") else "")
        lines.append(f"| {m['scenario']} | {agent} | {m['episodes']} | {100 * m['success_rate']:.1f}% "
                     f"| {100 * lo:.1f}-{100 * hi:.1f}% | {m['episodes'] - m['successes']} ({main}) "
                     f"| {m['footstep_deviation_m']['mean']:.3f} / {m['footstep_deviation_m']['max']:.3f} "
                     f"| {m['com_velocity_error_mps']['mean']:.3f} | {m['interventions_per_episode']:.1f} "
                     f"| {m.get('device', '-')} |")
    table = "\n".join(lines)
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(table + "\n")
    devices = sorted({m.get("device", "-") for m in rows})
    html = ["<html><head><meta charset='utf-8'><title>hrp4_mjx report</title></head><body>",
            f"<h1>hrp4_mjx evaluation report</h1><p>device: {', '.join(devices) or '-'}</p>"
            f"<pre>{table}</pre>"]
    for kind, path in sweeps.items():
        html.append(f"<h2>sweep: {kind}</h2><img src='{path}'>")
    for tag, m in sections:
        html.append(f"<h2>{tag}: {100 * m['success_rate']:.1f}% success</h2>"
                    f"<img src='{tag}/footsteps.png' width='48%'>"
                    f"<img src='{tag}/time_series.png' width='48%'>"
                    f"<p><a href='{tag}/metrics.json'>metrics.json</a></p>")
    html.append("</body></html>")
    with open(os.path.join(out, "index.html"), "w") as f:
        f.write("\n".join(html))
    return table


def run_report(agents, scenarios, episodes: int, out: str, seed: int = 0, sweep_episodes: int = 0,
               angles=(), forces=(), log=None) -> str:
    """Every scenario for every agent, and (sweep_episodes > 0) both sweeps, written under
    out with the table and the index page; returns the markdown table."""
    from hrp4_mjx.compat import free_compiled_code
    from hrp4_mjx.harness import evaluate

    os.makedirs(out, exist_ok=True)
    rows, sections = [], []
    for scenario in scenarios:
        for agent in agents:
            tag = f"{scenario}_{agent.name.split('@')[0]}"
            metrics, _ = scenario_outputs(agent, scenario, episodes, os.path.join(out, tag), seed=seed,
                                          log=log)
            rows.append(metrics)
            sections.append((tag, metrics))
            # every scenario compiles its own environment (~4,000 memory mappings of
            # machine code on a CPU): freed, so a long report stays under Linux's cap
            free_compiled_code()
    sweeps = {}
    if sweep_episodes > 0:
        sweeps_to_run = (("slope", evaluate.sweep_slope, angles), ("push", evaluate.sweep_push, forces))
        for kind, sweep, grid in sweeps_to_run:
            runs = []
            for agent in agents:
                runs.append(sweep(agent, grid, sweep_episodes, seed=seed, log=log))
                free_compiled_code()
            title = f"maximum {kind}, {sweep_episodes} episodes per point"
            sweeps[kind] = save_sweeps(out, kind, runs, title)
    return write_report(out, rows, sections, sweeps)
