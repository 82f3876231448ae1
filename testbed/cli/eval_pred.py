"""``testbed eval-pred``: evaluate predictors on ETH-UCY-format files with the TrajICL protocol."""

from __future__ import annotations

import argparse
from pathlib import Path

from testbed.errors import UserError

EXAMPLE = """example:
  testbed eval-pred ../shared/data/eth_ucy/{eth,hotel,zara1}.txt \\
      --predictors cvm_s,knn_stes,mix --json results/eval_pred.json
  testbed eval-pred ../shared/data/eth_ucy/*.txt \
      --predictors cvm_s,mix,trajicl@none,trajicl@stes,trajicl@pg_es,trajicl@pg_es_max
  (trajicl@VARIANT[:CHECKPOINT]; VARIANT in none|random|stes|pg_es|pg_es_max; default: the shipped checkpoint)"""


def register(sub) -> None:
    p = sub.add_parser("eval-pred", help="evaluate predictors on ETH-UCY text files (minADE20/minFDE20)",
                       description=__doc__, epilog=EXAMPLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="ETH-UCY text (frame ped x y), TrajNet++ .ndjson or .npz tracks")
    p.add_argument("--predictors", default="cvm_s,knn_stes,mix",
                   help="comma-separated registry names; 'trajicl:CKPT' passes a checkpoint (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling predictors (default: %(default)s)")
    p.add_argument("--frac", type=float, default=0.8, help="fraction of identities in the pool (default: %(default)s)")
    p.add_argument("--json", type=Path, default=None, help="write results as JSON here")
    p.add_argument("--plot", type=Path, default=None, help="bar plot PNG (default: next to --json)")
    p.set_defaults(func=run)


TRAJICL_VARIANTS = {
    "pg_es": {"selection": "pg_es", "pg_reduce": "min_similarity"},
    "pg_es_max": {"selection": "pg_es", "pg_reduce": "max_similarity"},
    "stes": {"selection": "stes"},
    "random": {"selection": "random"},
    "none": {"selection": "none"},
}
"""``trajicl@VARIANT``: how the examples are chosen (``none`` = zero-shot)."""


def _build(spec: str, seed: int):
    """A predictor from ``NAME`` or ``trajicl[@VARIANT][:CHECKPOINT]`` (default: PG-ES, shipped checkpoint)."""
    from testbed.predict import make_predictor

    name, _, arg = spec.partition(":")
    if name.split("@")[0] == "trajicl":
        variant = name.partition("@")[2] or "pg_es"
        if variant not in TRAJICL_VARIANTS:
            raise UserError(f"--predictors: unknown TrajICL variant {variant!r} in {spec!r}; "
                            f"known: {', '.join(TRAJICL_VARIANTS)}")
        if arg and not Path(arg).exists():
            raise UserError(f"--predictors: checkpoint {arg} does not exist")
        kwargs = {"checkpoint": arg} if arg else {}
        return make_predictor("trajicl", seed=seed, **kwargs, **TRAJICL_VARIANTS[variant])
    if arg:
        raise UserError(f"--predictors: {name!r} takes no ':' argument (got {spec!r})")
    if name in ("cvm_s", "knn_stes", "mix"):
        return make_predictor(name, seed=seed)
    if name == "oracle":
        raise UserError("--predictors: the oracle needs a simulator and cannot run on files")
    return make_predictor(name)


def run(args) -> int:
    from testbed.data.formats import read_tracks
    from testbed.experiments.eval_prediction import evaluate_tracks, markdown_table, plot_results, write_json

    if not 0 < args.frac < 1:
        raise UserError(f"--frac: {args.frac} must lie strictly between 0 and 1")
    specs = [s.strip() for s in args.predictors.split(",") if s.strip()]
    if not specs:
        raise UserError("--predictors: no predictor named")
    predictors = {s: _build(s, args.seed) for s in specs}
    results = []
    for f in args.files:
        results += evaluate_tracks(read_tracks(f), predictors, file=str(f), frac=args.frac, progress=True)
    print(markdown_table(results))
    config = {"files": [str(f) for f in args.files], "predictors": specs, "seed": args.seed, "frac": args.frac}
    if args.json:
        write_json(results, args.json, config)
        print(f"wrote {args.json}")
    plot = args.plot or (args.json.with_suffix(".png") if args.json else None)
    if plot:
        plot_results(results, plot)
        print(f"wrote {plot}")
    return 0
