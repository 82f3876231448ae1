"""``testbed eval-adapt``: the adaptation stress test on held-out procedural layouts.

Examples::

    testbed eval-adapt --out runs/adapt                          # 20 layouts, all methods
    testbed eval-adapt --layouts 4 --duration 120 --methods zero_shot,stes,pg_es_min --out runs/quick
"""

from __future__ import annotations

import argparse

from testbed.errors import UserError


def register(sub) -> None:
    p = sub.add_parser("eval-adapt", help="adaptation stress test on held-out procedural layouts",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="TrajICL checkpoint (default: the shipped one)")
    p.add_argument("--out", default="runs/adapt", help="output folder (adaptation.json/.md/.png)")
    p.add_argument("--layouts", type=int, default=20, help="held-out layouts (default %(default)s)")
    p.add_argument("--duration", type=float, default=240.0, help="simulated seconds per layout")
    p.add_argument("--query-stride", type=int, default=3, help="evaluate every n-th query start step")
    p.add_argument("--curve-layouts", type=int, default=6, help="layouts for the pool-size / M curves")
    p.add_argument("--finetune-steps", type=int, default=300, help="steps of the fine-tuning baselines")
    p.add_argument("--methods", default=None, help="comma-separated subset of the methods (default: all)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: many small calls; 2 threads contend on a 2-core machine)")
    p.set_defaults(func=run)


def run(args) -> int:
    from testbed.experiments.adaptation import METHODS, AdaptationConfig, run_adaptation
    from testbed.predict.trajicl.checkpoint import load_checkpoint
    from testbed.predict.trajicl.predictor import DEFAULT_CHECKPOINT

    methods = METHODS if not args.methods else tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise UserError(f"--methods: unknown {unknown}; known: {', '.join(METHODS)}")
    if args.layouts < 1 or args.query_stride < 1 or args.curve_layouts < 0 or not args.duration > 0:
        raise UserError("--layouts and --query-stride must be >= 1, --curve-layouts >= 0, --duration > 0")
    import torch

    torch.set_num_threads(max(1, args.threads))
    model, _ = load_checkpoint(args.checkpoint or DEFAULT_CHECKPOINT)
    cfg = AdaptationConfig(layouts=args.layouts, duration_s=args.duration, query_stride=args.query_stride,
                           curve_layouts=args.curve_layouts, finetune_steps=args.finetune_steps, seed=args.seed)
    payload = run_adaptation(model, cfg, args.out, methods)
    from testbed.experiments.adaptation import markdown_summary

    print(markdown_summary(payload))
    print(f"wrote {args.out}/adaptation.json, adaptation.md, adaptation.png")
    return 0
