"""The MPC before and after issue 13's planner changes, on the same episodes (robot invisible).

``python -m testbed.experiments.planner_ab AGENT LAYOUT[,LAYOUT] DENSITY SEEDS old|new`` prints the
collision / spawned-onto-robot / success counts and one JSON line of (layout, seed, outcome,
appeared) per episode. ``old`` is :class:`agents.MPCConfig` as it was (2 sampled instants per step,
16 headings, no near-term tier, no evasive samples); ``new`` the current defaults.
"""

from __future__ import annotations

import json
import sys
import time

OLD = dict(substeps=2, headings=16, w_near=0.0, evade_people=0)


def run(agent: str, layouts: list[str], density: float, seeds: int, which: str) -> list[tuple]:
    from agents import MPCConfig
    from testbed.experiments.eval_nav import make_episode_env

    out = []
    for layout in layouts:
        for seed in range(seeds):
            env, ag = make_episode_env(layout, density, agent, visible=False)
            if which == "old":
                ag.config = MPCConfig(**OLD)
            obs, info = env.reset(seed=seed)
            ag.reset(seed)
            while True:
                obs, _, term, trunc, info = env.step(ag.act(obs))
                if term or trunc:
                    break
            out.append((layout, seed, info["outcome"], bool(info.get("collision_appeared", False))))
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 5 or argv[4] not in ("old", "new"):
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    agent, layouts, density, seeds, which = argv[0], argv[1].split(","), float(argv[2]), int(argv[3]), argv[4]
    t0 = time.time()
    res = run(agent, layouts, density, seeds, which)
    col = sum(r[2] == "collision" for r in res)
    print(agent, which, density, "n", len(res), "collisions", col, "appeared",
          sum(r[2] == "collision" and r[3] for r in res), "success", sum(r[2] == "success" for r in res),
          "wall", round(time.time() - t0))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
