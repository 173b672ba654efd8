"""The Gymnasium environments against the CLI: same episodes, same expert outcomes,
declared spaces, clear errors. Run by scripts/test after `cargo test` has built
`target/debug/bench` (or the binary named by EQUIBENCH_BENCH)."""

import json
import math
import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import equibench

ROOT = Path(__file__).resolve().parents[2]
BENCH = Path(os.environ.get("EQUIBENCH_BENCH", ROOT / "target" / "debug" / "bench"))


def bench_eval_expert(task, setting, base):
    """`bench eval --method expert` of episode 0 of cell seed `base`: its JSON row."""
    if not BENCH.exists():
        pytest.fail(f"{BENCH} is missing: build it with `cargo build --bin bench` (or set EQUIBENCH_BENCH)")
    out = subprocess.run(
        [BENCH, "eval", "--task", task, "--method", "expert", "--setting", setting, "--episodes", "1",
         "--seed", str(base), "--json"],
        check=True, capture_output=True, text=True,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def python_expert_episode(task, setting, seed):
    """The expert's episode of `seed` stepped from Python: (success, steps, progress)."""
    env = equibench.make(task, setting)
    env.reset(seed=seed)
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(env.expert_action())
    return info["success"], info["steps"], info["progress"]


@pytest.mark.parametrize("task", equibench.TASKS)
@pytest.mark.parametrize("setting", equibench.SETTINGS)
def test_every_task_resets_and_steps_within_its_spaces(task, setting):
    env = equibench.make(task, setting)
    obs, info = env.reset(seed=equibench.eval_seed(0, 0))
    arms = env.arms
    assert obs["point_cloud"].shape == (env._native.cloud_points, 6)
    assert obs["state"].shape == (10 * arms,)
    assert obs in env.observation_space
    assert info["steps"] == 0 and info["outcome"] is None and info["ee_poses"].shape == (arms, 4, 4)
    for _ in range(3):
        action = env.expert_action()
        assert action in env.action_space
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs in env.observation_space
        assert math.isfinite(reward) and not truncated
    assert info["steps"] == 3
    # The state's poses are the info's, in the arm row's layout.
    pose = info["ee_poses"][0]
    np.testing.assert_allclose(obs["state"][:3], pose[:3, 3], atol=1e-6)
    np.testing.assert_allclose(obs["state"][3:9], np.concatenate([pose[:3, 0], pose[:3, 1]]), atol=1e-6)


@pytest.mark.parametrize(
    "task,setting,base",
    [
        ("rotate_triangle", "T", 0),
        ("rotate_triangle", "NP", 1),
        ("open_door", "NP", 2),
        ("fold_garment", "NP", 0),
        ("open_door", "NPO", 3),
    ],
)
def test_python_expert_rollout_is_bench_evals(task, setting, base):
    row = bench_eval_expert(task, setting, base)
    success, steps, progress = python_expert_episode(task, setting, equibench.eval_seed(base, 0))
    assert (success, steps, progress) == (row["success_rate"] == 1.0, row["steps_mean"], row["progress_mean"])
    # The same episode run by the Rust loop, with or without observations.
    for observe in (False, True):
        outcome, rust_steps, rust_progress = equibench.expert_rollout(task, setting, equibench.eval_seed(base, 0), observe)
        assert (outcome == "success", rust_steps, rust_progress) == (success, steps, progress)


def test_the_same_seed_gives_the_same_episode_and_another_seed_another():
    env = equibench.make("open_bottle_cap", "NP")
    first, _ = env.reset(seed=7)
    again, _ = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    for key in first:
        np.testing.assert_array_equal(first[key], again[key])
    assert not np.array_equal(first["point_cloud"], other["point_cloud"])
    # Unseeded resets continue the generator the seeded one set.
    env.reset(seed=3)
    a = [env.reset()[1]["episode_seed"] for _ in range(2)]
    env.reset(seed=3)
    b = [env.reset()[1]["episode_seed"] for _ in range(2)]
    assert a == b and a[0] != a[1]


def test_the_episode_truncates_at_the_step_limit():
    env = equibench.make("rotate_triangle", "T")
    obs, info = env.reset(seed=0)
    hold = obs["state"].astype(np.float64)  # the arm held where it starts
    total, ended = 0.0, False
    while not ended:
        _, reward, terminated, truncated, info = env.step(hold)
        total += reward
        ended = terminated or truncated
    assert truncated and not terminated and info["steps"] == env.step_limit and not info["success"]
    assert equibench.make("rotate_triangle", "NPO").step_limit == env.step_limit + equibench.TRANSIT_STEPS
    assert total == pytest.approx(info["progress"] - env.reset(seed=0)[1]["progress"], abs=1e-12)


# What the checker says of unbounded positions and free rotation columns, which
# the spaces declare on purpose (a position is wherever the scene is).
UNBOUNDED = re.compile(r"(minimum value is -infinity|maximum value is infinity|recommend using a symmetric and normalized)")


@pytest.mark.parametrize("task", ["open_door", "fling_garment"])
def test_gymnasiums_env_checker_passes(task):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(equibench.make(task, "NP"), skip_render_check=True)
    # Anything else it warns of (an observation outside its space, a reset that is
    # not deterministic) fails here.
    assert [str(w.message) for w in caught if not UNBOUNDED.search(str(w.message))] == []


def test_every_task_is_registered_with_gymnasium():
    assert set(equibench.ENV_IDS) == set(equibench.TASKS)
    env = gymnasium.make(equibench.ENV_IDS["open_door"], setting="NP")
    assert env.unwrapped.task == "open_door" and env.unwrapped.setting == "NP"
    assert equibench.ENV_IDS["open_bottle_cap"] == "equibench/OpenBottleCap-v0"


def test_bad_inputs_raise_exceptions_that_name_them():
    with pytest.raises(ValueError, match=re.escape("unknown task 'open_dor' (known: rotate_triangle, ")):
        equibench.make("open_dor")
    with pytest.raises(ValueError, match=re.escape("unknown setting 'XP' (expected T, NP or NPO)")):
        equibench.make("open_door", "XP")
    env = equibench.make("open_door")
    with pytest.raises(RuntimeError, match=r"step: call reset\(\) first"):
        env.step(np.zeros(10))
    with pytest.raises(ValueError, match="seed must be an integer from 0 to 2\\*\\*64 - 1, not -1"):
        env.reset(seed=-1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape("action has shape [3], but open_door takes one row of 10 numbers")):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match=re.escape("action has shape [2, 10]")):
        env.step(np.zeros((2, 10)))
    bad = env.expert_action()
    bad[4] = np.nan
    with pytest.raises(ValueError, match=re.escape("action[4] is NaN: every number of an action must be finite")):
        env.step(bad)
    with pytest.raises(ValueError, match="action must be an array of numbers"):
        env.step(["up"] * 10)
    assert env.step(env.expert_action())[4]["steps"] == 1  # the refused steps took none
    with pytest.raises(ValueError, match="base 2147483648 must be below 2\\*\\*31"):
        equibench.eval_seed(2**31, 0)


def test_stepping_an_ended_episode_is_refused():
    env = equibench.make("rotate_triangle", "T")
    env.reset(seed=equibench.eval_seed(0, 0))
    terminated = False
    while not terminated:
        _, _, terminated, _, info = env.step(env.expert_action())
    assert info["success"]
    with pytest.raises(RuntimeError, match=r"has ended \(success after \d+ steps\); call reset\(\)"):
        env.step(env.action_space.sample())
    with pytest.raises(RuntimeError, match="expert_action: the episode"):
        env.expert_action()


def pose(angle_z, translation):
    c, s = math.cos(angle_z), math.sin(angle_z)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = translation
    return m


def test_the_geodesic_metric_matches_its_closed_form():
    a, b = pose(0.0, [0, 0, 0]), pose(0.3, [0.03, 0.04, 0.0])
    assert equibench.geodesic_distance(a, b) == pytest.approx(math.hypot(0.3, 0.05), abs=1e-12)
    # The shorter trajectory is padded with its last pose.
    long = np.stack([a, b, b])[:, None]
    short = np.stack([a])[:, None]
    assert equibench.trajectory_distance(long, short) == pytest.approx(2 * math.hypot(0.3, 0.05) / 3, abs=1e-12)
    scaled = np.eye(4)
    scaled[:3, :3] *= 2
    with pytest.raises(ValueError, match="a: matrix is not a rotation"):
        equibench.geodesic_distance(scaled, b)
    with pytest.raises(ValueError, match=re.escape("has shape (3, 4), expected (4, 4)")):
        equibench.geodesic_distance(np.eye(4)[:3], b)
    with pytest.raises(ValueError, match="a has 1 arms and b has 2"):
        equibench.trajectory_distance(long, np.stack([np.eye(4), np.eye(4)])[None])


def test_the_readmes_example_is_the_example_file_and_runs():
    readme = (ROOT / "python" / "README.md").read_text()
    example = (ROOT / "python" / "examples" / "evaluate.py").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    assert example in blocks, "python/README.md's example differs from python/examples/evaluate.py"
    out = subprocess.run([sys.executable, ROOT / "python" / "examples" / "evaluate.py"], check=True,
                         capture_output=True, text=True).stdout
    assert out == "rotate_triangle T: 100%\nrotate_triangle NP: 100%\n"


def test_a_copy_continues_the_episode_exactly_and_pickles():
    import copy
    import pickle

    env = equibench.make("open_door", "NP")
    env.reset(seed=equibench.eval_seed(0, 3))
    for _ in range(4):
        env.step(env.expert_action())
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    for _ in range(3):
        action = env.expert_action()
        obs, reward, *_ = env.step(action)
        for twin in twins:
            assert np.array_equal(twin.expert_action(), action)
            twin_obs, twin_reward, *_ = twin.step(action)
            assert np.array_equal(twin_obs["point_cloud"], obs["point_cloud"]), "the cameras' noise replays"
            assert np.array_equal(twin_obs["state"], obs["state"]) and twin_reward == reward
    fresh = copy.deepcopy(equibench.make("rotate_triangle"))
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(10))


def test_degenerate_rotation_columns_are_refused():
    env = equibench.make("open_door")
    env.reset(seed=equibench.eval_seed(0, 0))
    action = env.expert_action()
    for columns in ([0.0] * 6, [1.0, 0.0, 0.0, -2.0, 0.0, 0.0]):
        bad = action.copy()
        bad[3:9] = columns
        with pytest.raises(ValueError, match=r"action\[3:9\] \(arm 0's two rotation columns\) are parallel or zero"):
            env.step(bad)
    env.step(action)  # the episode is unharmed
    assert env._info()["steps"] == 1


def test_registered_specs_carry_the_longest_step_limit():
    for task, env_id in equibench.ENV_IDS.items():
        spec = gymnasium.spec(env_id)
        npo = equibench.make(task, "NPO")
        assert spec.max_episode_steps == npo.step_limit == equibench.make(task).step_limit + equibench.TRANSIT_STEPS
    # Through Gymnasium's TimeLimit, an NPO episode runs to its own end.
    env = gymnasium.make("equibench/OpenDoor-v0", setting="NPO")
    env.reset(seed=equibench.eval_seed(0, 0))
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(env.unwrapped.expert_action())
    assert info["success"] and info["steps"] < env.spec.max_episode_steps


def test_record_video_films_an_expert_episode(tmp_path):
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(
        gymnasium.make("equibench/RotateTriangle-v0", render_mode="rgb_array"),
        video_folder=str(tmp_path / "videos"),
        episode_trigger=lambda i: True,
        disable_logger=True,
    )
    env.reset(seed=equibench.eval_seed(0, 0))
    frame = env.unwrapped.render()
    assert frame.shape == (320, 320, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20, "a scene, not a blank"
    for _ in range(15):
        env.step(env.unwrapped.expert_action())
    env.close()
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 1000, videos
    with pytest.raises(ValueError, match="render_mode 'human' is not one of"):
        equibench.make("open_door", render_mode="human")
