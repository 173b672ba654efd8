"""Success rate of a policy over 20 T and 20 NP episodes of a task, the episodes
`bench eval --seed 0` runs. A policy is any callable from (observation, env) to an
action row; this one is the scripted expert."""

import equibench


def expert(observation, env):
    return env.expert_action()


def success_rate(policy, task, setting, episodes=20, base=0):
    env = equibench.make(task, setting)
    successes = 0
    for i in range(episodes):
        observation, info = env.reset(seed=equibench.eval_seed(base, i))
        done = False
        while not done:
            observation, reward, terminated, truncated, info = env.step(policy(observation, env))
            done = terminated or truncated
        successes += info["success"]
    return successes / episodes


for setting in ("T", "NP"):
    print(f"rotate_triangle {setting}: {success_rate(expert, 'rotate_triangle', setting):.0%}")
