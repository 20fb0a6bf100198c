"""The cost of running a sweep on Dask: the default dither sweep in this process and on a
LocalCluster of 2 workers, side by side in one run; the scheduler's overhead per task; the
memory of a chunk.

    python scripts/bench_sweep.py                  # the default 10x10 grid over 16 cases
    python scripts/bench_sweep.py --grid 4x4 --duration 20

The two runs score the same candidates over the same cases and must give the same scores (the
bench checks it); their wall times and ratio are printed. Then 200 no-op tasks give the
scheduler's round trip per task, and one chunk's peak Python memory (tracemalloc) per rig
gives the largest chunk a worker's memory holds.
"""

from __future__ import annotations

import time
import tracemalloc


from cli import parser_for

import numpy as np


def _noop(k: int) -> int:
    return k


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--grid", default="10x10", help="dither grid, AMPLITUDESxWIDTHS")
    parser.add_argument("--duration", type=float, help="hold length, s (default 60)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    args = parser.parse_args(argv)
    from controller.params import Params
    from twin.studies import sweep, tuning

    a, w = (int(v) for v in args.grid.split("x"))
    params = tuning.scoring_params(Params())
    amps, widths = tuning.grid((0.0, 5.0), (1.0, 300.0), a, w)
    amps, widths = np.append(amps, tuning.PAPER[0]), np.append(widths, tuning.PAPER[1])
    cases = tuning.make_cases(params, 0.3, 4, 3, True)
    print(f"{len(amps)} candidates x {len(cases)} cases")
    t0 = time.perf_counter()
    here = tuning.score(params, amps, widths, cases, 2, None, args.duration)
    t_here = time.perf_counter() - t0
    print(f"in this process (2 rollout threads): {t_here:.1f} s", flush=True)
    with sweep.cluster(f"local:{args.workers}") as client:
        t0 = time.perf_counter()
        there = tuning.score(params, amps, widths, cases, 1, None, args.duration, client)
        t_there = time.perf_counter() - t0
        print(f"LocalCluster of {args.workers} workers: {t_there:.1f} s", flush=True)
        for name in here.results:
            for metric, value in here.results[name].items():
                assert (value == there.results[name][metric]).all(), (name, metric)
        print(f"same scores; cluster / in-process wall time: {t_there / t_here:.3f}")
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(200), pure=False))
        per_task = (time.perf_counter() - t0) / 200
        print(f"scheduler round trip: {per_task * 1e3:.2f} ms a task (200 no-op tasks)")
    n = len(cases)  # one candidate's rigs, as a chunk
    tracemalloc.start()
    tuning.score(params, amps[:1], widths[:1], cases, 1, None, args.duration)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"one chunk of {n} rigs: peak {peak / 1e6:.1f} MB, {peak / n / 1e3:.0f} kB a rig")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
