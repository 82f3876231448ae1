"""``testbed train``: simulate procedural training layouts, then train TrajICL in two stages.

Example::

    testbed train --out runs/train --layouts 100 --duration 150     # the shipped checkpoint's recipe
    testbed train --out runs/tiny --preset tiny --layouts 4 --steps 50 50 --duration 40

Windows of each layout are cached in ``OUT/data/FAMILY_SEED.npz`` (skipped when present), and
training resumes from the state in OUT, so an interrupted run continues where it stopped. Layouts
come from :func:`scenes.splits.training_layouts`; the held-out evaluation layouts are never used.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from tqdm import tqdm

from testbed.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("train", help="train TrajICL on simulated procedural layouts",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/train", help="output folder (checkpoints, log, data cache)")
    p.add_argument("--config", help="TOML file with a TrainConfig (fields of testbed.predict.trajicl.train)")
    p.add_argument("--preset", help="model preset (cpu, paper, tiny); overrides the config's model")
    p.add_argument("--layouts", type=int, default=100, help="number of procedural training layouts")
    p.add_argument("--val-layouts", type=int, default=4, help="of those, held out for validation")
    p.add_argument("--duration", type=float, default=150.0, help="simulated seconds per layout")
    p.add_argument("--stride", type=int, default=2, help="window start stride [steps]")
    p.add_argument("--steps", type=int, nargs=2, metavar=("STAGE1", "STAGE2"), help="optimiser steps per stage")
    p.add_argument("--freeze-encoder", action="store_true",
                   help="stage 2 trains only RCPE, the in-context predictor and the heads (examples encoded once)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a shared 2-core machine 2 threads ran 10x slower)")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.set_defaults(func=run)


def layout_windows(layouts: list[tuple[str, int]], data_dir: Path, duration_s: float, stride: int):
    """Windows of each layout, simulated once and cached as ``data_dir/FAMILY_SEED.npz``."""
    from scenes.procedural import sample_scene
    from testbed.data.formats import read_windows, write_windows
    from testbed.data.simulated import simulate_windows

    data_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for family, seed in tqdm(layouts, desc="simulating layouts", unit="layout"):
        path = data_dir / f"{family}_{seed}.npz"
        recipe = {"family": family, "seed": seed, "duration_s": duration_s, "stride": stride}
        if path.exists():
            windows, meta = read_windows(path)
            if meta.get("recipe") == recipe:
                out.append(windows)
                continue
        scene = sample_scene(family, seed)
        windows = simulate_windows(scene, duration_s=duration_s, seed=seed, stride=stride)
        windows.scene_names = [f"{family}_{seed}"]
        write_windows(windows, path, meta={"recipe": recipe, "scene_source": scene.source})
        out.append(windows)
    return out


def run(args) -> int:
    from scenes.splits import training_layouts
    from testbed.predict.trajicl.config import preset
    from testbed.predict.trajicl.train import TrainConfig, load_train_config, train

    if args.layouts < 2 or not 0 <= args.val_layouts < args.layouts:
        raise UserError(f"--layouts must be >= 2 and --val-layouts in [0, layouts), got {args.layouts}, {args.val_layouts}")
    if not args.duration > 0 or args.stride < 1:
        raise UserError("--duration must be > 0 and --stride >= 1")
    config = load_train_config(args.config) if args.config else TrainConfig()
    changes = {"val_groups": args.val_layouts, "seed": args.seed}
    if args.preset:
        changes["model"] = preset(args.preset)
    if args.threads is not None:
        changes["threads"] = args.threads
    stage2 = config.stage2
    if args.steps:
        changes["stage1"] = dataclasses.replace(config.stage1, steps=args.steps[0])
        stage2 = dataclasses.replace(stage2, steps=args.steps[1])
    if args.freeze_encoder:
        stage2 = dataclasses.replace(stage2, freeze_encoder=True)
    changes["stage2"] = stage2
    config = dataclasses.replace(config, **changes)

    out = Path(args.out)
    layouts = training_layouts(args.layouts)
    data = layout_windows(layouts, out / "data", args.duration, args.stride)
    (out / "layouts.json").write_text(json.dumps({"train": layouts[: args.layouts - args.val_layouts],
                                                  "validation": layouts[args.layouts - args.val_layouts:]}, indent=1))
    result = train(config, data, out)
    print(f"checkpoint: {result.checkpoint}")
    for stage, loss in sorted(result.final_loss.items()):
        print(f"stage {stage}: final training loss {loss:.3f} m")
    for stage, val in sorted(result.val.items()):
        print(f"stage {stage}: validation {val}")
    return 0
