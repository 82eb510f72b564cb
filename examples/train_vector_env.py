"""Train a small lane-change policy in safin's vector environment, with and without SafIn.

A compact PPO (Gaussian policy and value MLPs, GAE) in plain PyTorch on
:class:`safin.envs.LaneChangeVectorEnv` (natively batched, next-step autoreset).
With ``--shield`` every action passes through the SafIn supervisor (F assessed with
``--assess``), so exploration itself is safe; the policy gradient uses the agent's own
(pre-shield) action. Prints the collision and success rates of the episodes that
ended in each part of training.

Usage::

    python examples/train_vector_env.py --minutes 2 --arms none safin
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torch import nn

from safin.envs import LaneChangeVectorEnv

OBS_MEAN = np.array([1.75, 30.0, 0.0, 20.0, 30.0, 20.0, 30.0], dtype=np.float32)
OBS_STD = np.array([1.75, 5.0, 1.0, 15.0, 5.0, 15.0, 5.0], dtype=np.float32)


class ActorCritic(nn.Module):
    """Gaussian policy (state-independent log std) and value function."""

    def __init__(self, hidden: int = 64) -> None:
        super().__init__()
        self.pi = nn.Sequential(
            nn.Linear(7, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 2),
        )
        self.v = nn.Sequential(
            nn.Linear(7, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 1),
        )
        self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def dist(self, x: torch.Tensor) -> torch.distributions.Normal:
        """The action distribution at standardised observations ``x``."""
        return torch.distributions.Normal(self.pi(x), self.log_std.exp())


def train(shield: bool, minutes: float, num_envs: int, seed: int, assess: str) -> dict:
    """Train one arm for ``minutes``; return the per-update log."""
    torch.manual_seed(seed)
    env = LaneChangeVectorEnv(
        num_envs, shield=shield, assess=assess, normalize_actions=True
    )
    net = ActorCritic()
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    obs, _ = env.reset(seed=seed)
    horizon, gamma, lam = 32, 0.99, 0.95
    prev_done = np.zeros(num_envs, dtype=bool)
    log = []  # (elapsed, episodes ended, collisions, successes)
    t0 = time.perf_counter()
    rng_steps = 0
    while time.perf_counter() - t0 < minutes * 60:
        buf = {k: [] for k in ("o", "a", "logp", "r", "term", "done", "valid", "o2")}
        ended = coll = succ = 0
        for _ in range(horizon):
            x = torch.as_tensor((obs - OBS_MEAN) / OBS_STD)
            with torch.no_grad():
                d = net.dist(x)
                a = d.sample()
                logp = d.log_prob(a).sum(-1)
            o2, r, te, tr, info = env.step(a.numpy())
            valid = ~prev_done  # the step after an episode end is a reset: masked
            done = (te | tr) & valid
            ended += int(done.sum())
            coll += int((info["collided"] & done).sum())
            succ += int((info["success"] & done).sum())
            for k, v in (
                ("o", x),
                ("a", a),
                ("logp", logp),
                ("r", r),
                ("term", te & valid),
                ("done", done),
                ("valid", valid),
                ("o2", (o2 - OBS_MEAN) / OBS_STD),
            ):
                buf[k].append(
                    torch.as_tensor(np.asarray(v, dtype=np.float32))
                    if not torch.is_tensor(v)
                    else v
                )
            prev_done = done
            obs = o2
            rng_steps += 1
        o = torch.stack(buf["o"])
        a = torch.stack(buf["a"])
        logp_old = torch.stack(buf["logp"])
        r = torch.stack(buf["r"])
        term, done, valid = (torch.stack(buf[k]) for k in ("term", "done", "valid"))
        with torch.no_grad():
            v = net.v(o).squeeze(-1)
            v2 = net.v(torch.stack(buf["o2"])).squeeze(-1)
        adv = torch.zeros_like(r)
        last = torch.zeros(num_envs)
        for t in reversed(range(horizon)):
            delta = r[t] + gamma * v2[t] * (1 - term[t]) - v[t]
            last = delta + gamma * lam * (1 - done[t]) * last
            adv[t] = last
        ret = adv + v
        m = valid.bool().reshape(-1)
        o, a, logp_old, adv, ret = (
            z.reshape(-1, *z.shape[2:])[m] for z in (o, a, logp_old, adv, ret)
        )
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        for _ in range(4):
            for idx in torch.randperm(o.shape[0]).split(1024):
                d = net.dist(o[idx])
                ratio = (d.log_prob(a[idx]).sum(-1) - logp_old[idx]).exp()
                pg = -torch.min(
                    ratio * adv[idx], ratio.clamp(0.8, 1.2) * adv[idx]
                ).mean()
                vl = ((net.v(o[idx]).squeeze(-1) - ret[idx]) ** 2).mean()
                opt.zero_grad()
                (pg + 0.5 * vl).backward()
                nn.utils.clip_grad_norm_(net.parameters(), 0.5)
                opt.step()
        log.append((time.perf_counter() - t0, ended, coll, succ))
    return {"log": log, "env_steps": rng_steps * num_envs}


def summarize(name: str, res: dict, parts: int = 4) -> list[dict]:
    """Rates of the episodes that ended in each part of training."""
    log = np.array(res["log"])
    rows = []
    for i, chunk in enumerate(np.array_split(log, parts)):
        n, c, s = chunk[:, 1].sum(), chunk[:, 2].sum(), chunk[:, 3].sum()
        rows.append(
            {
                "arm": name,
                "part": f"{i + 1}/{parts}",
                "until_s": float(chunk[-1, 0]),
                "episodes": int(n),
                "collisions": int(c),
                "collision_pct": 100 * c / max(n, 1),
                "success_pct": 100 * s / max(n, 1),
            }
        )
    return rows


def main() -> None:
    """Train the arms and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="training time per arm")
    ap.add_argument("--num-envs", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--assess", default="oracle", choices=["learned", "aggressive", "oracle"]
    )
    ap.add_argument(
        "--arms", nargs="+", default=["none", "safin"], choices=["none", "safin"]
    )
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for arm in args.arms:
        res = train(arm == "safin", args.minutes, args.num_envs, args.seed, args.assess)
        part = summarize(arm, res)
        for p in part:
            p["env_steps_total"] = res["env_steps"]
        rows += part
        print(json.dumps(part), flush=True)
    print()
    print(
        "| arm | part of training | until [s] | episodes ended | collisions | successes |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['arm']} | {r['part']} | {r['until_s']:.0f} | {r['episodes']} | "
            f"{r['collisions']} ({r['collision_pct']:.3f} %) | {r['success_pct']:.1f} % |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
