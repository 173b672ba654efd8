"""The cost of the Python step against the Rust rollout of the same episodes: the
expert's episodes run once stepped from Python (an observation after every step,
as a policy reads them) and once by the Rust loop with an observation captured
every step (`expert_rollout(..., observe=True)`), alternately, best of three.
The Python loop captures one observation more per episode (the one `reset`
returns); the last column divides that out (the ratio per captured observation).

    .deps/venv/bin/python python/examples/step_cost.py [task ...]
"""

import sys
import time

import equibench


def python_episode(env, seed):
    env.reset(seed=seed)
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(env.expert_action())
        done = terminated or truncated
    return info["steps"]


def main(tasks):
    print(f"{'task':<16} {'steps':>6} {'rust ms/step':>13} {'python ms/step':>15} {'ratio':>6} {'per capture':>12}")
    for task in tasks:
        env = equibench.make(task, "T")
        seeds = [equibench.eval_seed(0, i) for i in range(3)]
        best_rust = best_python = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            steps = sum(equibench.expert_rollout(task, "T", s, True)[1] for s in seeds)
            best_rust = min(best_rust, time.perf_counter() - start)
            start = time.perf_counter()
            assert sum(python_episode(env, s) for s in seeds) == steps
            best_python = min(best_python, time.perf_counter() - start)
        print(
            f"{task:<16} {steps:>6} {1e3 * best_rust / steps:>13.2f} {1e3 * best_python / steps:>15.2f}"
            f" {best_python / best_rust:>6.3f} {best_python / (steps + len(seeds)) / (best_rust / steps):>12.3f}"
        )


if __name__ == "__main__":
    main(sys.argv[1:] or list(equibench.TASKS))
