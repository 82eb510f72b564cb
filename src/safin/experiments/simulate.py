"""`safin simulate`: run scenario files under a planner and write docs/formats.md §2 results."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from safin.config import physics_from_overrides
from safin.io import atomic_write_text, dumps_line, result_to_dict, write_json
from safin.planners.registry import make_planner
from safin.sim.model_check import model_excess_message, trajectory_model_excess
from safin.sim.perception import make_perception
from safin.sim.rollout import RolloutResult, rollout
from safin.sim.scenario import (
    ScenarioBatch,
    group_by_config,
    load_scenario_file,
    load_scenario_lines,
    with_physics,
)

__all__ = ["run_scenarios", "simulate_files"]


def run_scenarios(
    batches: list[ScenarioBatch],
    planner: str,
    assess: str = "learned",
    *,
    params: dict[str, float] | None = None,
    noise: str = "uniform",
    seed: int = 0,
) -> list[tuple[RolloutResult, int, ScenarioBatch]]:
    """Simulate one-row batches, grouped by config; returns (result, row, group) per input.

    ``params`` override every scenario's ``params`` (the world's constants, incl.
    latency and error bounds; the planner is told them); ``noise`` draws the
    perception errors (:mod:`safin.sim.perception`, seeded by ``seed``).
    """
    if params:
        batches = [
            with_physics(b, **physics_from_overrides(params, b.cfg.physics).to_dict())
            for b in batches
        ]
    out: list[tuple[RolloutResult, int, ScenarioBatch] | None] = [None] * len(batches)
    for g, (idx, group) in enumerate(group_by_config(batches)):
        phys = group.cfg.physics
        pl = make_planner(planner, phys, assess=assess, dt=group.cfg.dt)
        perc = make_perception(noise, phys, np.random.SeedSequence([seed, g]))
        res = rollout(pl, group, record=True, perception=perc)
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
    params: dict[str, float] | None = None,
    noise: str = "uniform",
    seed: int = 0,
    strict_model: bool = False,
) -> str:
    """Run ``safin simulate``; returns the one-line summary printed to the user.

    All inputs are validated and all scenarios simulated before anything is written.
    A replayed L or F that leaves the worst-case model of the analysis
    (:mod:`safin.sim.model_check`) gets a warning on stderr, or, with
    ``strict_model``, a ValueError (exit status 2) before anything runs.
    """
    if scenario is not None:
        batches = [load_scenario_file(scenario)]
    elif batch is not None:
        batches = load_scenario_lines(batch)
    else:
        raise ValueError("give a scenario file or a batch file")
    for i, b in enumerate(batches):
        name = b.names[0] if b.names else f"scenario-{i}"
        msg = model_excess_message(trajectory_model_excess(b), 0, name)
        if msg is not None:
            if strict_model:
                raise ValueError(f"{msg} (--strict-model)")
            print(f"warning: {msg}", file=sys.stderr)
    runs = run_scenarios(
        batches, planner, assess, params=params, noise=noise, seed=seed
    )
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
