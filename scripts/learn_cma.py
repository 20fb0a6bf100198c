"""Learn a balancing policy from scratch: CMA-ES over linear state feedback, on the twin.

    python scripts/learn_cma.py --out runs/learnt_policy.py
    python scripts/sim.py --scenario hold --policy runs/learnt_policy.py:policy
    python scripts/hardware.py --port /dev/ttyUSB0 --policy runs/learnt_policy.py:policy

The policy is u = -K . [x, x_dot, theta, theta_dot] (controller.policy.LinearPolicy), K found
by the ``cma`` package from K = 0. Each generation scores every candidate on ``--episodes``
balance episodes (the rod released near upright, sensor noise, the 50 Hz estimate from the
counts, the shield) in one vector environment (twin/envs/vector_env.py): the candidates x episodes
rigs step together in mujoco.rollout. The score is the mean return of each candidate's first
episodes, ``--seconds`` long; the search stops when the best candidate's mean return reaches
``--target`` of the most an episode can earn, or after ``--generations``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cli import check_writable, parser_for, fail


def episode_returns(venv, gains: np.ndarray, episodes: int, seed: int) -> np.ndarray:
    """Each candidate's mean return over ``episodes`` episodes: ``gains`` is (candidates, 4),
    the vector env has candidates * episodes sub-envs, candidate-major. Each sub-env's policy
    is the supervisor's LQR law (controller.laws.lqr) with its candidate's K, capped at the
    voltage limit."""
    from controller import laws

    obs, _ = venv.reset(seed=seed)
    K = np.repeat(gains, episodes, axis=0).T  # (4, sub-envs): each law term element-wise
    limit = venv.params.voltage_limit
    total = np.zeros(venv.num_envs)
    running = np.ones(venv.num_envs, bool)
    while running.any():
        u = np.clip(laws.lqr(K, *obs.T), -limit, limit)
        obs, reward, terminated, truncated, _ = venv.step(u[:, None])
        total += np.where(running, reward, 0.0)
        running &= ~(terminated | truncated)
    return total.reshape(len(gains), episodes).mean(axis=1)


def _parser():
    parser = parser_for(__doc__)
    parser.add_argument("--out", default="runs/learnt_policy.py", help="the policy file")
    parser.add_argument("--episodes", type=int, default=8, help="per candidate and generation")
    parser.add_argument("--seconds", type=float, default=20.0, help="episode length, s")
    parser.add_argument("--generations", type=int, default=60, help="budget")
    parser.add_argument(
        "--target",
        type=float,
        default=0.997,
        help="of the most an episode earns: 0.95 stops at the first K that keeps the rod up, "
        "which hunted +-0.05 rad on the emulator; 0.997 held it within 0.02 rad (seeds 0-2)",
    )
    parser.add_argument("--sigma", type=float, default=20.0, help="CMA-ES's first step, V/unit")
    parser.add_argument("--seed", type=int, default=0, help="seed of CMA-ES and the episodes")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    check_writable(args.out, "--out")
    try:
        import cma
    except ImportError:
        fail("learn_cma.py needs the cma package: pip install -e '.[env]'", code=2)
    from controller.params import Params
    from twin.envs.vector_env import RigVectorEnv

    params = Params()
    es = cma.CMAEvolutionStrategy(np.zeros(4), args.sigma, {"seed": args.seed + 1, "verbose": -9})
    venv = RigVectorEnv(es.popsize * args.episodes, "balance", params, time_limit=args.seconds)
    most = args.seconds * params.control_rate  # a reward of 1 every period
    start = time.perf_counter()
    (score, K), episodes = _search(es, venv, args, most, start)
    venv.close()
    _write_policy(args, K, score / most, episodes, start)
    print(f"wrote {args.out}: run it with --policy {args.out}:policy")
    return 0 if score >= args.target * most else 1


def _search(es, venv, args, most: float, start: float):
    """The generations: each scores every candidate K (V per unit of the state) on
    --episodes episodes, prints a line, and the search stops once the best candidate's mean
    return reaches --target of ``most`` (the most an episode earns). The best (mean return,
    K) of all, and the episodes run; ``start`` is the wall clock's (s) for the lines."""
    episodes, best = 0, (-np.inf, None)
    for generation in range(args.generations):
        gains = np.array(es.ask())
        scores = episode_returns(venv, gains, args.episodes, args.seed + 1000 * generation)
        es.tell(list(gains), list(-scores))
        episodes += venv.num_envs
        k = int(np.argmax(scores))
        if scores[k] > best[0]:
            best = (scores[k], gains[k])
        print(
            f"generation {generation + 1}: best mean return {scores[k] / most:.3f} of the "
            f"most, K = {np.round(gains[k], 2).tolist()} ({episodes} episodes, "
            f"{time.perf_counter() - start:.0f} s)",
            flush=True,
        )
        if scores[k] >= args.target * most:
            break
    return best, episodes


def _write_policy(args, K, share: float, episodes: int, start: float) -> None:
    """The policy file: the learnt K as a LinearPolicy, with its mean return (``share`` of the
    most an episode earns) and what the search took as a comment."""
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(
        '"""A balancing policy learnt by scripts/learn_cma.py (CMA-ES, linear feedback)."""\n\n'
        "from controller.policy import LinearPolicy\n\n"
        f"# mean return {share:.3f} of the most over {args.episodes} episodes of "
        f"{args.seconds:g} s; {episodes} episodes, {time.perf_counter() - start:.0f} s\n"
        "policy = LinearPolicy(\n    [" + ", ".join(repr(float(k)) for k in K) + "]\n)\n"
    )


if __name__ == "__main__":
    raise SystemExit(main())
