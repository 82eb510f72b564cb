"""RSS and the CBF filter as shields of the gymnasium environments."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from safin.envs.vector import LaneChangeVectorEnv


@pytest.mark.parametrize("kind", ["rss", "cbf"])
def test_filter_shield_cuts_collisions_of_a_reckless_agent(kind: str) -> None:
    def run(shield: bool | str) -> tuple[int, int]:
        env = LaneChangeVectorEnv(num_envs=256, classes=(4,), shield=shield)
        env.reset(seed=3)
        hits = interventions = 0
        for _ in range(60):
            # full lateral acceleration, no braking: collides often unshielded
            act = np.tile(np.array([0.0, 1.0], np.float32), (256, 1))
            *_, info = env.step(act)
            hits += int(np.sum(info["collided"]))
            interventions += int(np.sum(info.get("decision", np.zeros(1)) > 0))
        env.close()
        return hits, interventions

    raw, _ = run(False)
    shielded, inter = run(kind)
    assert raw > 20
    assert shielded < raw / 4 and inter > 0


def test_unknown_shield_name() -> None:
    with pytest.raises(ValueError, match="shield"):
        LaneChangeVectorEnv(num_envs=2, shield="nope")
