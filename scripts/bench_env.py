"""Throughput of the vector environment against Gymnasium's SyncVectorEnv of the same env.

    python scripts/bench_env.py --envs 64 --steps 200 --rounds 3

Each round steps both for ``--steps`` periods with the same random volts, side by side in one
process (interleaved, so a busy machine slows both alike), and prints env-steps per second
and their ratio; the median of the rounds' ratios is the result.
"""

from __future__ import annotations

import statistics
import time


from cli import parser_for

import numpy as np


def steps_per_second(env, actions: np.ndarray) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return actions.shape[0] * actions.shape[1] / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = parser_for(__doc__)
    parser.add_argument("--envs", type=int, default=64, help="environments in the vector")
    parser.add_argument("--steps", type=int, default=200, help="periods a round")
    parser.add_argument("--rounds", type=int, default=3, help="rounds timed; the median is shown")
    args = parser.parse_args(argv)
    import gymnasium

    from twin.envs.gym_env import RigEnv
    from twin.envs.vector_env import RigVectorEnv

    from controller.params import Params

    limit = args.steps * Params().control_period + 1.0  # no episode ends inside a round
    vector = RigVectorEnv(args.envs, "swingup", time_limit=limit)
    sync = gymnasium.vector.SyncVectorEnv(
        [lambda: RigEnv("swingup", time_limit=limit) for _ in range(args.envs)]
    )
    rng = np.random.default_rng(0)
    ratios = []
    for k in range(args.rounds):
        actions = rng.uniform(-6.0, 6.0, size=(args.steps, args.envs, 1))
        ours, theirs = steps_per_second(vector, actions), steps_per_second(sync, actions)
        ratios.append(ours / theirs)
        print(
            f"round {k + 1}: RigVectorEnv {ours:,.0f} env-steps/s, SyncVectorEnv "
            f"{theirs:,.0f} env-steps/s: {ratios[-1]:.2f}x",
            flush=True,
        )
    print(
        f"median ratio over {args.rounds} rounds at {args.envs} envs: "
        f"{statistics.median(ratios):.2f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
