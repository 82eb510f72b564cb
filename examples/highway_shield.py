"""Collision rate of lane-changing agents on highway-env, with and without SafIn.

Real highway-env traffic (IDM / MOBIL vehicles, kinematic bicycles, two lanes). The
ego is put in the middle of the traffic and told to change into the adjacent lane;
each episode ends at a crash, when the ego is entirely in the target lane, or after
``--duration`` seconds. Agents (both act in safin's (a_x, a_y) frame):

* ``aggressive``: a traffic-blind, time-optimal lane change (bang-bang a_y at 1 m/s²
  towards the target lane centre) while matching the target-lane leader's speed;
* ``random``: a_x ~ U[−3, 3], a_y ~ U[−1, 2] m/s², independently every step.

With ``--action discrete`` highway-env's own ``DiscreteMetaAction`` is used instead
(the shield vets each meta-action over the control period; the ego's target speeds
span 0-30 m/s so that SLOWER can brake it): ``aggressive`` asks for
the lane change towards the target lane at every step, ``random`` draws LANE_LEFT,
IDLE, LANE_RIGHT, FASTER, SLOWER uniformly.

Usage::

    python examples/highway_shield.py --episodes 300 --agent aggressive random
    python examples/highway_shield.py --episodes 300 --action discrete

Both arms use the same seeds (same traffic at reset, and the random agent draws from a
generator seeded per episode) and the same own-lane guard. The episodes of every arm are
split into chunks that run in parallel (``--jobs``), longest arms first; the counts do not
depend on the number of jobs or chunks.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

import numpy as np

from safin.integrations.highway_env import (
    BRAKING_TARGET_SPEEDS,
    MODEL_MISMATCH,
    SafinHighwayShield,
    highway_physics,
    make_highway_env,
)


def agent_action(
    kind: str, info: dict[str, Any], w_l: float, rng: np.random.Generator
) -> np.ndarray:
    """The agent's (a_x, a_y) [m/s^2] from the safin state in ``info``."""
    _x, y, vx, vy, _xl, vxl, _xf, _vxf = info["safin_state"]
    if kind == "random":
        return np.array([rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 2.0)])
    a = 1.0
    rem = w_l - y
    stop = vy * abs(vy) / (2 * a)
    ay = a if rem - stop > 1e-3 else -a
    return np.array([np.clip(0.5 * (vxl - vx), -3.0, 3.0), ay])


def discrete_action(
    kind: str, env: SafinHighwayShield, rng: np.random.Generator
) -> int:
    """The agent's meta-action index (LANE_LEFT 0, IDLE 1, LANE_RIGHT 2, ...)."""
    if kind == "random":
        return int(rng.integers(0, 5))
    pair = env.lane_pair
    assert pair is not None
    return 0 if pair.target[2] < pair.origin[2] else 2


def run_arm(
    agent: str,
    shield: bool,
    episodes: int,
    seed: int,
    density: float,
    duration: float,
    action: str = "continuous",
    first: int = 0,
    model: str = "derived",
) -> dict[str, Any]:
    """Run episodes ``first`` .. ``first + episodes - 1``; return the counts."""
    phys = None  # the shield's default: shield_physics (measured model mismatch)
    if model != "derived":
        from highway_env.vehicle.kinematics import Vehicle

        if model == "margins":  # the earlier hand-tuned margins (+1 m on p_m)
            phys = highway_physics(
                vehicle_length=Vehicle.LENGTH, vehicle_width=Vehicle.WIDTH
            )
        else:  # "errors": the error bounds alone, p_m = l (not enough: README)
            m = MODEL_MISMATCH
            phys = highway_physics(
                vehicle_length=Vehicle.LENGTH,
                vehicle_width=Vehicle.WIDTH,
                longitudinal_margin=0.0,
                err_x=m["err_x"],
                err_v=m["err_v"],
            )
    env = SafinHighwayShield(
        # The agents read safin's state from ``info``, so the observation is unused:
        # a coarse Lidar (8 sectors, 30 m), highway-env's cheapest real observation,
        # keeps the run fast (0.8 ms a step against 2.9 ms for its 16-sector, 60 m
        # default; its default Kinematics, built in pandas, costs 6.5 ms).
        make_highway_env(
            density=density,
            duration=duration,
            action=action,
            observation={"type": "LidarObservation", "cells": 8, "maximum_range": 30},
            # FASTER / SLOWER between 0 and 30 m/s: highway-env's default target
            # speeds (20, 25, 30) cannot brake the ego behind a slower vehicle
            target_speeds=None if action == "continuous" else BRAKING_TARGET_SPEEDS,
        ),
        shield=shield,
        task="lane-change",
        action_mode="safin" if action == "continuous" else "highway",
        phys=phys,
    )
    c: dict[str, Any] = {
        "episodes": 0,
        "crashed": 0,
        "crash_target": 0,
        "crash_other": 0,
        "success": 0,
        "steps": 0,
        "hesitate": 0,
        "abort": 0,
    }
    t0 = time.perf_counter()
    for ep in range(first, first + episodes):
        rng = np.random.default_rng([seed, ep])
        _, info = env.reset(seed=seed + ep)
        while True:
            if action == "continuous":
                a: Any = agent_action(agent, info, env.phys.w_l, rng)
            else:
                a = discrete_action(agent, env, rng)
            _, _, term, trunc, info = env.step(a)
            c["steps"] += 1
            c["hesitate"] += info.get("decision", 0) == 1
            c["abort"] += info.get("decision", 0) == 2
            if term or trunc:
                break
        c["episodes"] += 1
        c["crashed"] += bool(info["crashed"])
        c["crash_target"] += info["crash_kind"] == "target"
        c["crash_other"] += info["crash_kind"] == "other"
        c["success"] += bool(info["success"])
    c["wall_s"] = time.perf_counter() - t0
    env.close()
    return c


def main() -> None:
    """Run the comparison and print a table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument(
        "--agent",
        nargs="+",
        default=["aggressive", "random"],
        choices=["aggressive", "random"],
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--density", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument(
        "--action",
        default="continuous",
        choices=["continuous", "discrete"],
        help="highway-env's ContinuousAction or its DiscreteMetaAction",
    )
    ap.add_argument(
        "--model",
        default="derived",
        choices=["derived", "margins", "errors"],
        help="continuous shield: the measured model mismatch (error bounds and the "
        "rotated-box p_m; the default), the earlier hand-tuned +1 m on p_m, or the "
        "error bounds alone",
    )
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="worker processes"
    )
    ap.add_argument(
        "--chunk", type=int, default=25, help="episodes per task (load balancing)"
    )
    args = ap.parse_args()
    if args.episodes < 1 or args.chunk < 1 or args.jobs < 1:
        ap.error("--episodes, --chunk and --jobs must be at least 1")
    arms = [(agent, shield) for agent in args.agent for shield in (False, True)]
    # Shielded arms run longer (the shield keeps episodes alive): submit them first.
    tasks = [
        (arm, first, min(args.chunk, args.episodes - first))
        for arm in sorted(arms, key=lambda a: not a[1])
        for first in range(0, args.episodes, args.chunk)
    ]
    t0 = time.perf_counter()
    totals: dict[tuple[str, bool], dict[str, Any]] = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {
            pool.submit(
                run_arm,
                agent,
                shield,
                count,
                args.seed,
                args.density,
                args.duration,
                args.action,
                first,
                args.model,
            ): (agent, shield)
            for (agent, shield), first, count in tasks
        }
        for fut in as_completed(futures):
            arm = futures[fut]
            c = fut.result()
            if arm in totals:
                for k, v in c.items():
                    totals[arm][k] += v
            else:
                totals[arm] = c
    rows = []
    for agent, shield in arms:
        c = totals[(agent, shield)]
        c.update(agent=agent, shield=shield, action=args.action, model=args.model)
        rows.append(c)
        print(json.dumps(c), flush=True)
    print()
    print(f"elapsed: {time.perf_counter() - t0:.0f} s with {args.jobs} job(s)")
    total = sum(c["wall_s"] for c in rows)
    print(f"sum of the arms' compute times: {total:.0f} s")
    print(
        "| agent | shield | episodes | collisions | with target-lane L/F | other | success | hesitate / abort steps | compute [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for c in rows:
        n = c["episodes"]
        print(
            f"| {c['agent']} | {'SafIn' if c['shield'] else 'none'} | {n} | "
            f"{c['crashed']} ({100 * c['crashed'] / n:.1f} %) | {c['crash_target']} | "
            f"{c['crash_other']} | {c['success']} ({100 * c['success'] / n:.1f} %) | "
            f"{c['hesitate']} / {c['abort']} of {c['steps']} | {c['wall_s']:.0f} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
