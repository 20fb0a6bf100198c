"""Headless regression run: every closed-loop scenario over a few seeds, against baselines.

    python scripts/regress.py                       # exit 1 on any regression
    python scripts/regress.py --set cart_friction=2.0   # a sabotaged twin: reports, exits 1
    python scripts/regress.py --update              # refresh twin/baselines.json (explicit)

Tolerances are in twin/regress.py (TOLERANCES); the bars are the paper's experiments.
"""

from __future__ import annotations

import argparse

from cli import add_param_args, params_from_args
from twin import regress


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(regress.SEEDS))
    parser.add_argument(
        "--update", action="store_true", help="write the results as the new baselines"
    )
    parser.add_argument("--workers", type=int, default=2, help="processes (2 cores here)")
    parser.add_argument("--verbose", action="store_true", help="print every metric")
    add_param_args(parser)
    args = parser.parse_args(argv)
    params = params_from_args(args)
    results = regress.evaluate(params, args.seeds, workers=args.workers)
    if args.update:
        regress.save_baselines(results)
        print(f"baselines written to {regress.BASELINES} ({len(results)} runs)")
        return 0
    rows, regressions = regress.compare(results, regress.load_baselines())
    print(f"{'scenario':9s} {'seed':>4s} {'metric':18s} {'now':>10s} {'baseline':>10s}  verdict")
    for r in rows:
        if args.verbose or r.verdict in ("worse", "better"):
            print(
                f"{r.scenario:9s} {r.seed:4d} {r.metric:18s} {_fmt(r.now):>10s} "
                f"{_fmt(r.base):>10s}  {r.verdict}"
            )
    counts = {v: sum(r.verdict == v for r in rows) for v in ("same", "better", "worse")}
    print(
        f"{len(results)} runs, {len(rows)} metrics: {counts['same']} same, "
        f"{counts['better']} better, {counts['worse']} worse"
    )
    if regressions:
        print("REGRESSIONS:")
        for line in regressions:
            print(f"  {line}")
        return 1
    print("no regressions")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
