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

Usage::

    python examples/highway_mismatch.py --episodes 100
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np
from highway_shield import agent_action  # the same agents, examples/highway_shield.py

from safin.integrations.highway_env import SafinHighwayShield, make_highway_env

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


def main() -> None:
    """Measure both agents and print the results as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    out = [measure(agent, args.episodes, args.seed) for agent in AGENTS]
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as fh:
            fh.write(text + "\n")


if __name__ == "__main__":
    main()
