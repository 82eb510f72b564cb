"""`safin simulate`: run scenario files under a planner and write SPEC 11.2 results."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from safin.io import atomic_write_text, dumps_line, result_to_dict, write_json
from safin.planners.registry import make_planner
from safin.sim.rollout import RolloutResult, rollout
from safin.sim.scenario import (
    ScenarioBatch,
    group_by_config,
    load_scenario_file,
    load_scenario_lines,
)

__all__ = ["run_scenarios", "simulate_files"]


def run_scenarios(
    batches: list[ScenarioBatch], planner: str, assess: str = "learned"
) -> list[tuple[RolloutResult, int, ScenarioBatch]]:
    """Simulate one-row batches, grouped by config; returns (result, row, group) per input."""
    out: list[tuple[RolloutResult, int, ScenarioBatch] | None] = [None] * len(batches)
    for idx, group in group_by_config(batches):
        pl = make_planner(planner, group.cfg.physics, assess=assess, dt=group.cfg.dt)
        res = rollout(pl, group, record=True)
        for row, i in enumerate(idx):
            out[i] = (res, row, group)
    return [o for o in out if o is not None]


def simulate_files(
    *,
    scenario: Path | None,
    batch: Path | None,
    planner: str,
    assess: str,
    out: Path | None,
    plot: Path | None,
) -> str:
    """Run ``safin simulate``; returns the one-line summary printed to the user.

    All inputs are validated and all scenarios simulated before anything is written.
    """
    if scenario is not None:
        batches = [load_scenario_file(scenario)]
    elif batch is not None:
        batches = load_scenario_lines(batch)
    else:
        raise ValueError("give a scenario file or a batch file")
    runs = run_scenarios(batches, planner, assess)
    results = []
    for res, row, group in runs:
        name = group.names[row] if group.names else f"scenario-{row}"
        has_p = bool(group.state0.p_mask()[row])
        results.append(result_to_dict(res, row, planner, name, has_p=has_p))
    if plot is not None:
        from safin.viz.plots import plot_scenario

        res, row, group = runs[0]
        assert res.traj is not None
        r0 = results[0]
        status = (
            "collision"
            if r0["collided"]
            else ("success" if r0["success"] else "no lane change")
        )
        plot_scenario(
            res.traj,
            row,
            group.cfg.physics,
            plot,
            title=f"{r0['name']} - planner {planner} - {status}",
            collision_time=r0["collision_time"],
        )
    if out is not None:
        if scenario is not None:
            write_json(out, results[0])
        else:
            atomic_write_text(out, "".join(dumps_line(r) + "\n" for r in results))
    n = len(results)
    coll = sum(r["collided"] for r in results)
    succ = sum(r["success"] for r in results)
    if n == 1:
        r = results[0]
        lct = r["lane_change_time"]
        return (
            f"{r['name']}: planner={planner} collided={r['collided']}"
            + (
                f" at t={r['collision_time']:.1f}s with {r['collided_with']}"
                if r["collided"]
                else ""
            )
            + f" success={r['success']}"
            + (f" lane_change_time={lct:.1f}s" if lct is not None else "")
            + f" final_y={r['final_y']:.2f}m"
        )
    fy = float(np.mean([r["final_y"] for r in results]))
    return f"{n} scenarios: planner={planner} collided={coll} success={succ} mean_final_y={fy:.2f}m"
