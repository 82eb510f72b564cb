"""Train stable-baselines3's PPO on safin/LaneChange-v0, with and without the SafIn shield.

Needs the ``sb3`` extra (``pip install -e '.[sb3]'``: stable-baselines3 and gymnasium).
Each arm trains PPO (``MlpPolicy``, SB3's defaults, actions normalised to [−1, 1]²)
on ``--n-envs`` copies of the environment made by SB3's own ``make_vec_env``, counts
the collisions of the episodes that end during training, and then evaluates the
trained policy (deterministic actions) on ``--eval-episodes`` fresh episodes, with the
shield of its arm. With ``--shield`` every action, in training and in evaluation,
passes through the SafIn supervisor (F assessed with ``--assess``), so exploration
itself is safe; PPO learns from the action it proposed.

Usage::

    python examples/train_sb3.py                       # a short run (20,000 steps per arm)
    python examples/train_sb3.py --timesteps 200000 --n-envs 16 --json ppo.json
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import safin.envs  # noqa: F401  (registers safin/LaneChange-v0)


class EpisodeCounter(BaseCallback):
    """Counts the episodes that end during training, their collisions and successes."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes = self.collisions = self.successes = self.interventions = 0

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=True):
            self.interventions += int(info.get("decision", 0) > 0)
            if done:
                self.episodes += 1
                self.collisions += bool(info["collided"])
                self.successes += bool(info["success"])
        return True


def evaluate(model: PPO, env_kwargs: dict[str, Any], episodes: int, seed: int) -> dict:
    """Run the trained policy on fresh episodes; count collisions and successes."""
    env = make_vec_env(
        "safin/LaneChange-v0", n_envs=1, seed=seed, env_kwargs=env_kwargs
    )
    n = coll = succ = 0
    obs = env.reset()
    while n < episodes:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = env.step(action)
        if dones[0]:
            n += 1
            coll += bool(infos[0]["collided"])
            succ += bool(infos[0]["success"])
    env.close()
    return {"eval_episodes": n, "eval_collisions": coll, "eval_successes": succ}


def run_arm(shield: bool, args: argparse.Namespace) -> dict[str, Any]:
    """Train and evaluate one arm."""
    kw: dict[str, Any] = {"normalize_actions": True, "shield": shield}
    if shield:
        kw["assess"] = args.assess
    env = make_vec_env(
        "safin/LaneChange-v0", n_envs=args.n_envs, seed=args.seed, env_kwargs=kw
    )
    model = PPO("MlpPolicy", env, seed=args.seed, verbose=0, device="cpu")
    counter = EpisodeCounter()
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=counter)
    train_s = time.perf_counter() - t0
    env.close()
    row = {
        "arm": "SafIn shield" if shield else "none",
        "timesteps": int(model.num_timesteps),
        "train_episodes": counter.episodes,
        "train_collisions": counter.collisions,
        "train_successes": counter.successes,
        "train_intervention_steps": counter.interventions,
        "train_s": train_s,
    }
    row.update(evaluate(model, kw, args.eval_episodes, args.seed + 10_000))
    return row


def main() -> None:
    """Train both arms and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=20_000, help="PPO steps per arm")
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--eval-episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--assess", default="aggressive", choices=["learned", "aggressive", "oracle"]
    )
    ap.add_argument(
        "--arms", nargs="+", default=["none", "safin"], choices=["none", "safin"]
    )
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    rows = []
    for arm in args.arms:
        row = run_arm(arm == "safin", args)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print()
    print(
        "| shield | PPO steps | training episodes | training collisions | "
        "eval episodes | eval collisions | eval successes | training [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        n, e = max(r["train_episodes"], 1), max(r["eval_episodes"], 1)
        print(
            f"| {r['arm']} | {r['timesteps']} | {r['train_episodes']} | "
            f"{r['train_collisions']} ({100 * r['train_collisions'] / n:.1f} %) | "
            f"{r['eval_episodes']} | {r['eval_collisions']} "
            f"({100 * r['eval_collisions'] / e:.1f} %) | "
            f"{r['eval_successes']} ({100 * r['eval_successes'] / e:.1f} %) | "
            f"{r['train_s']:.0f} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
