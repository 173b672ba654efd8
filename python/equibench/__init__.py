"""equibench's six manipulation tasks (the ET-SEED simulation study) as Gymnasium
environments, built from the project's Rust simulator.

    import equibench
    env = equibench.make("open_door", setting="NP")
    obs, info = env.reset(seed=equibench.eval_seed(0, 0))
    obs, reward, terminated, truncated, info = env.step(env.expert_action())

Every task is also registered with Gymnasium: ``gymnasium.make("equibench/OpenDoor-v0",
setting="NP")``; ``ENV_IDS`` maps task names to ids.
"""

import gymnasium

from equibench import _native
from equibench._native import ARM_WIDTH, SETTINGS, TASKS, TRANSIT_STEPS, demo_seed, eval_seed, expert_rollout
from equibench.env import EquibenchEnv, geodesic_distance, make, trajectory_distance

ENV_IDS = {task: "equibench/" + "".join(word.title() for word in task.split("_")) + "-v0" for task in TASKS}

for _task, _id in ENV_IDS.items():
    if _id not in gymnasium.registry:
        # The longest any setting runs (NPO's): the environment truncates itself at its
        # own setting's limit, so Gymnasium's TimeLimit never cuts an episode short.
        gymnasium.register(
            id=_id,
            entry_point="equibench.env:EquibenchEnv",
            kwargs={"task": _task},
            max_episode_steps=_native.step_limit(_task, "NPO"),
        )

__all__ = [
    "ARM_WIDTH",
    "ENV_IDS",
    "SETTINGS",
    "TRANSIT_STEPS",
    "TASKS",
    "EquibenchEnv",
    "demo_seed",
    "eval_seed",
    "expert_rollout",
    "geodesic_distance",
    "make",
    "trajectory_distance",
]
