"""``testbed train``: train TrajICL in two stages on simulated procedural layouts.

Example::

    testbed train --out runs/train --layouts 100 --duration 150     # the shipped checkpoint's recipe
    testbed train --out runs/tiny --preset tiny --layouts 4 --steps 50 50 --duration 40
    testbed generate runs/data --scenes 400 && testbed train --data runs/data --out runs/big

Without ``--data`` the layouts are first generated into ``OUT/data`` (a ``testbed generate``
dataset without exports, on the parallel backend; finished layouts are skipped). With ``--data``
an existing dataset is used; its last ``--val-layouts`` shards are the validation scenes. Training
resumes from the state in OUT, so an interrupted run continues where it stopped. Generated
training layouts never use the held-out evaluation seeds.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from testbed.errors import UserError
from testbed.cli.args import count, duration, seed


def register(sub) -> None:
    from testbed.parallel import add_backend_arguments

    p = sub.add_parser("train", help="train TrajICL on simulated procedural layouts",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/train", help="output folder (checkpoints, log, data cache)")
    p.add_argument("--config", help="TOML file with a TrainConfig (fields of testbed.predict.trajicl.train)")
    p.add_argument("--preset", help="model preset (cpu, paper, tiny); overrides the config's model")
    p.add_argument("--data", help="a dataset folder made by `testbed generate` (default: generate --layouts into OUT/data)")
    p.add_argument("--layouts", type=count(1), default=100, help="number of procedural training layouts (without --data)")
    p.add_argument("--val-layouts", type=count(0), default=4, help="of those, held out for validation")
    p.add_argument("--duration", type=duration, default=150.0, help="simulated seconds per layout")
    p.add_argument("--stride", type=count(1), default=2, help="window start stride [steps]")
    p.add_argument("--steps", type=count(0), nargs=2, metavar=("STAGE1", "STAGE2"), help="optimiser steps per stage")
    p.add_argument("--freeze-encoder", action="store_true",
                   help="stage 2 trains only RCPE, the in-context predictor and the heads (examples encoded once)")
    p.add_argument("--threads", type=count(1, 1024), default=1,
                   help="torch CPU threads (default 1: on a shared 2-core machine 2 threads ran 10x slower)")
    p.add_argument("--seed", type=seed, default=0, help="training seed")
    p.add_argument("--stream-shards", type=count(1), default=None, metavar="K",
                   help="hold only K scenes (shards) in memory at a time instead of the whole dataset")
    add_backend_arguments(p, default_workers_help="the CPUs of this machine; used to generate the layouts")
    p.set_defaults(func=run)


def training_dataset(args):
    """The Dataset to train on: ``--data``, or ``--layouts`` generated (and cached) in ``OUT/data``."""
    from testbed.data.dataset import Dataset
    from testbed.data.generate import GenerateConfig, generate_dataset
    from testbed.parallel import backend_options

    if args.data:
        return Dataset(args.data)
    config = GenerateConfig(scenes=args.layouts, duration_s=args.duration, stride=args.stride, exports=())
    result = generate_dataset(config, Path(args.out) / "data", **backend_options(args))
    if result.failures:
        raise UserError(f"train: {len(result.failures)} layout(s) failed to simulate\n" + result.report.summary())
    return Dataset(Path(args.out) / "data")


def run(args) -> int:
    from testbed.predict.trajicl.config import preset
    from testbed.predict.trajicl.train import TrainConfig, load_train_config, train

    if not args.data and (args.layouts < 2 or not 0 <= args.val_layouts < args.layouts):
        raise UserError(f"--layouts must be >= 2 and --val-layouts in [0, layouts), got {args.layouts}, {args.val_layouts}")
    if not args.duration > 0 or args.stride < 1:
        raise UserError("--duration must be > 0 and --stride >= 1")
    config = load_train_config(args.config) if args.config else TrainConfig()
    changes = {"val_groups": args.val_layouts, "seed": args.seed}
    if args.preset:
        changes["model"] = preset(args.preset)
    if args.threads is not None:
        changes["threads"] = args.threads
    if args.stream_shards is not None:
        changes["stream_shards"] = args.stream_shards
    stage2 = config.stage2
    if args.steps:
        changes["stage1"] = dataclasses.replace(config.stage1, steps=args.steps[0])
        stage2 = dataclasses.replace(stage2, steps=args.steps[1])
    if args.freeze_encoder:
        stage2 = dataclasses.replace(stage2, freeze_encoder=True)
    changes["stage2"] = stage2
    config = dataclasses.replace(config, **changes)

    out = Path(args.out)
    dataset = training_dataset(args)
    if not 0 <= args.val_layouts < len(dataset):
        raise UserError(f"--val-layouts must lie in [0, {len(dataset)}) for the {len(dataset)} scenes of {dataset.path}")
    layouts = [[s.family, s.seed] for s in dataset.shards]
    n_train = len(layouts) - args.val_layouts
    out.mkdir(parents=True, exist_ok=True)
    (out / "layouts.json").write_text(json.dumps({"dataset": str(dataset.path), "train": layouts[:n_train],
                                                  "validation": layouts[n_train:]}, indent=1))
    result = train(config, dataset, out)
    print(f"checkpoint: {result.checkpoint}")
    for stage, loss in sorted(result.final_loss.items()):
        print(f"stage {stage}: final training loss {loss:.3f} m")
    for stage, val in sorted(result.val.items()):
        print(f"stage {stage}: validation {val}")
    return 0
