"""How far highway-env's ego departs from safin's point mass in one step.

The SafIn shield on highway-env (:mod:`safin.integrations.highway_env`) analyses the
ego as safin's point mass: a command (a_x, a_y) held for one step moves it by
v·δt + a·δt²/2 on each axis. highway-env moves a kinematic bicycle instead, so after
each step the ego is not exactly where the analysis put it. This script measures the
difference, step by step, in the same episodes as ``examples/highway_shield.py``
(shielded, both agents): the measured safin state after the step against the point
mass integrated from the state before it with the applied action.

The supervisor re-measures the ego every step, so the difference does not
accumulate; it is a one-step error of the ego's predicted state. In the analysis only
the gaps to L and F matter, so an error of the ego's position (speed) by at most e is
the same as errors of L's and F's positions (speeds) relative to it by at most e: the
perception-error bounds ``err_x`` and ``err_v`` of the robust supervisor
(docs/method.md §5.9). Laterally the robust analysis has no error bound; the body's
extra lateral extent (heading) and the lateral error are covered by the width the
supervisor assumes, so the script reports the lateral numbers that size it.

With ``--action discrete`` it measures the discrete shield's vetting instead: its
prediction of each meta-action is a copy of highway-env's own vehicle, so the script
reports the ego's distance from the predicted end of each step (none expected) and
the largest heading relative to the lane along the predicted sub-steps, which sizes
the discrete shield's margins (``DISCRETE_MISMATCH``).

Usage::

    python examples/highway_mismatch.py --episodes 100
    python examples/highway_mismatch.py --episodes 60 --action discrete
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np
from highway_shield import (  # the same agents, examples/highway_shield.py
    BRAKING_TARGET_SPEEDS,
    agent_action,
    discrete_action,
)

from safin.integrations.highway_env import SafinHighwayShield, make_highway_env
from safin.integrations.highway_meta import predict_meta

AGENTS = ("aggressive", "random")


def measure(
    agent: str, episodes: int, seed: int, shield: bool = True
) -> dict[str, Any]:
    """Largest and 99.9th-percentile one-step differences over the episodes."""
    env = SafinHighwayShield(
        make_highway_env(
            density=2.0,
            duration=8.0,
            observation={"type": "LidarObservation", "cells": 8, "maximum_range": 30},
        ),
        shield=shield,
        task="lane-change",
        action_mode="safin",
    )
    dt = env.dt
    rows: list[tuple[float, float, float, float, float]] = []
    for ep in range(episodes):
        rng = np.random.default_rng([seed, ep])
        _, info = env.reset(seed=seed + ep)
        while True:
            s0 = np.asarray(info["safin_state"], dtype=np.float64)
            _, _, term, trunc, info = env.step(
                agent_action(agent, info, env.phys.w_l, rng)
            )
            if info.get("crashed"):
                break
            s1 = np.asarray(info["safin_state"], dtype=np.float64)
            ax, ay = (float(v) for v in info["applied_action"])
            x, y, vx, vy = s0[:4]
            t_stop = vx / -ax if ax < 0 else math.inf
            h = min(dt, t_stop)
            px = x + vx * h + 0.5 * ax * h * h
            pvx = max(vx + ax * dt, 0.0)
            py = y + vy * dt + 0.5 * ay * dt * dt
            pvy = vy + ay * dt
            psi = math.atan2(s1[3], max(s1[2], 1e-9))
            rows.append(
                (abs(s1[0] - px), abs(s1[2] - pvx), abs(s1[1] - py), abs(s1[3] - pvy),
                 abs(psi))
            )  # fmt: skip
            if term or trunc:
                break
    env.close()
    a = np.asarray(rows)
    names = ("dx", "dvx", "dy", "dvy", "heading")
    return {
        "agent": agent,
        "episodes": episodes,
        "steps": int(a.shape[0]),
        "max": {n: float(a[:, i].max()) for i, n in enumerate(names)},
        "p99.9": {n: float(np.quantile(a[:, i], 0.999)) for i, n in enumerate(names)},
    }


def measure_discrete(agent: str, episodes: int, seed: int) -> dict[str, Any]:
    """The discrete shield's mismatch: heading along the vetted sub-steps, end error.

    Unshielded, so that the agents' own meta-actions run: before each step the
    vetting's prediction of the chosen meta-action (highway-env's vehicle and
    controller, copied) gives the ego's heading relative to its lane at every
    sub-step; after it, the ego's distance from the predicted end position.
    """
    env = SafinHighwayShield(
        make_highway_env(
            density=2.0,
            duration=8.0,
            action="discrete",
            observation={"type": "LidarObservation", "cells": 8, "maximum_range": 30},
            target_speeds=BRAKING_TARGET_SPEEDS,
        ),
        shield=False,
        task="lane-change",
        action_mode="highway",
    )
    psi_max, err, steps = 0.0, 0.0, 0
    for ep in range(episodes):
        rng = np.random.default_rng([seed, ep])
        env.reset(seed=seed + ep)
        while True:
            u: Any = env.env.unwrapped
            ego, net = u.vehicle, u.road.network
            a = discrete_action(agent, env, rng)
            label = dict(u.action_type.actions)[a]
            pred = predict_meta(ego, label, env.substeps, 1.0 / env.sim_frequency)
            for p, hd in zip(pred.position, pred.heading, strict=True):
                lane = net.get_lane(net.get_closest_lane_index(p, hd))
                s_lane, _ = lane.local_coordinates(p)
                rel = (hd - lane.heading_at(s_lane) + math.pi) % (2 * math.pi) - math.pi
                psi_max = max(psi_max, abs(rel))
            _, _, term, trunc, _ = env.step(a)
            steps += 1
            if ego.crashed:
                break
            end = np.asarray(ego.position) - pred.position[-1]
            err = max(err, float(np.hypot(end[0], end[1])))
            if term or trunc:
                break
    env.close()
    return {"agent": agent, "episodes": episodes, "steps": steps,
            "max": {"heading": psi_max, "end_position": err}}  # fmt: skip


def main() -> None:
    """Measure both agents and print the results as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--action",
        default="continuous",
        choices=["continuous", "discrete"],
        help="the continuous shield's one-step mismatch, or the discrete vetting's",
    )
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    run = measure if args.action == "continuous" else measure_discrete
    out = [run(agent, args.episodes, args.seed) for agent in AGENTS]
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
