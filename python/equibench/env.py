"""The equibench tasks as Gymnasium environments.

One environment is one task in one setting (``T``: training poses, ``NP``: new
SE(3) poses of the whole cell, ``NPO``: of the cell with the arms where ``T``
starts them, and ``TRANSIT_STEPS`` more steps to get there). ``reset(seed=s)``
starts the episode that ``bench eval`` runs for episode seed ``s``
(``eval_seed(base, i)`` gives those of ``bench eval --seed base``), and stepping
with the expert's rows replays ``bench eval --method expert``.

Observations follow the datasets' layout (``bench demos``, the DP3 zarr layout):

- ``point_cloud``: ``[N, 6]`` float32, xyz in the world (m) and rgb in [0, 1];
- ``state``: ``[10·arms]`` float32, per arm the position (m), the 6-D rotation (the
  first two columns of R) and the gripper (1 closed, 0 open).

An action is the datasets' action row, ``[10·arms]``: per arm the target position,
the 6-D rotation (any two non-parallel columns: Gram–Schmidt makes them a rotation;
parallel or zero columns are refused with a ``ValueError``) and the gripper command
(clamped to [0, 1]). It is read at float64, the precision of ``expert_action()``.

An environment copies (``copy.deepcopy``) and pickles: the copy replays the episode's
seed and every call that changed it (observations draw the cameras' noise, the
expert keeps its phase), so it continues exactly as the original would.

The reward is the step's gain in the task's progress (so an episode's return is its
final progress minus its first); ``terminated`` on success, a body fallen off the
work surface (outcome ``fell``) or a simulator failure, ``truncated`` at the task's
step limit.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from equibench import _native

INF = np.inf


def _row_bounds(arms: int, gripper: tuple[float, float], rotation: float) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a row of ``arms`` arm rows: position unbounded, the rotation's
    numbers within ``±rotation``, the gripper within ``gripper``."""
    low = np.array([-INF] * 3 + [-rotation] * 6 + [gripper[0]])
    high = np.array([INF] * 3 + [rotation] * 6 + [gripper[1]])
    return np.tile(low, arms), np.tile(high, arms)


class EquibenchEnv(gymnasium.Env):
    """One equibench task in one setting; see the module's docstring."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str, setting: str = "T", render_mode: str | None = None, render_size: int = 320):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']} (or None)")
        self.render_mode, self.render_size = render_mode, render_size
        self._native = _native.Env(task, setting)
        self.task, self.setting = self._native.task, self._native.setting
        arms, points = self._native.arms, self._native.cloud_points
        self.arms, self.step_limit = arms, self._native.step_limit
        cloud_low = np.tile(np.array([-INF, -INF, -INF, 0.0, 0.0, 0.0], dtype=np.float32), (points, 1))
        cloud_high = np.tile(np.array([INF, INF, INF, 1.0, 1.0, 1.0], dtype=np.float32), (points, 1))
        # A state's rotation columns are unit vectors and its gripper 0 or 1.
        state_low, state_high = _row_bounds(arms, (0.0, 1.0), 1.0)
        self.observation_space = spaces.Dict(
            {
                "point_cloud": spaces.Box(cloud_low, cloud_high, dtype=np.float32),
                "state": spaces.Box(state_low.astype(np.float32), state_high.astype(np.float32), dtype=np.float32),
            }
        )
        # An action's rotation columns may be any non-parallel pair.
        action_low, action_high = _row_bounds(arms, (0.0, 1.0), INF)
        self.action_space = spaces.Box(action_low, action_high, dtype=np.float64)
        self.episode_seed: int | None = None
        self._progress = 0.0
        # What changed the native episode since its reset, in order, for copies:
        # ("observe",), ("step", row) and ("expert",).
        self._calls: list[tuple] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Starts the episode of ``seed``; without one, an episode seed drawn from
        the generator that the last seeded reset set."""
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        if seed is not None:
            self._native.reset(seed)  # checks the seed before Gymnasium sees it
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(0, 2**63))
            self._native.reset(seed)
        self.episode_seed = seed
        self._calls = []
        info = self._info()
        self._progress = info["progress"]
        return self._observation(), info

    def step(self, action):
        try:
            row = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action must be an array of numbers: {e}") from None
        self._native.step(row.ravel().tolist(), list(row.shape))
        self._calls.append(("step", row.ravel().tolist(), list(row.shape)))
        info = self._info()
        reward = info["progress"] - self._progress
        self._progress = info["progress"]
        outcome = info["outcome"]
        terminated = outcome in ("success", "fell", "sim_failure")
        truncated = outcome == "timeout"
        return self._observation(), reward, terminated, truncated, info

    def render(self):
        """With ``render_mode="rgb_array"``: the scene now as ``[H, W, 3]`` uint8, from a
        camera fixed in the world in front of the cell and above it, the end effectors
        drawn as spheres (for people and videos: the policy's observation is the cloud)."""
        if self.render_mode is None:
            return None
        size = self.render_size
        return np.frombuffer(self._native.render(size, size), dtype=np.uint8).reshape(size, size, 3)

    def expert_action(self) -> np.ndarray:
        """The scripted expert's action row for this step, ``[10·arms]`` float64.
        The expert plans from the true state; asking twice in a step gives the same row."""
        row = self._native.expert_action()
        self._calls.append(("expert",))
        return np.array(row, dtype=np.float64)

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_native"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._native = _native.Env(self.task, self.setting)
        if self.episode_seed is not None:
            self._native.reset(self.episode_seed)
            for call in self._calls:
                if call[0] == "observe":
                    self._native.observe()
                elif call[0] == "step":
                    self._native.step(call[1], call[2])
                else:
                    self._native.expert_action()

    def _observation(self) -> dict[str, np.ndarray]:
        cloud, state, _ = self._native.observe()
        self._calls.append(("observe",))
        return {
            "point_cloud": np.frombuffer(cloud, dtype=np.float32).reshape(-1, 6),
            "state": np.frombuffer(state, dtype=np.float32),
        }

    def _info(self) -> dict[str, Any]:
        steps, progress, outcome, failure, poses, grippers, slips = self._native.status()
        return {
            "episode_seed": self.episode_seed,
            "steps": steps,
            "success": outcome == "success",
            "progress": progress,
            "outcome": outcome,
            "sim_failure": failure,
            "ee_poses": np.array(poses).reshape(self.arms, 4, 4),
            "grippers": np.array(grippers),
            "slips": slips,
        }


def make(task: str, setting: str = "T", render_mode: str | None = None) -> EquibenchEnv:
    """The environment of ``task`` in ``setting`` (``T``, ``NP`` or ``NPO``), unwrapped."""
    return EquibenchEnv(task, setting, render_mode)


def _matrices(name: str, a, expected: str, ndim: int) -> np.ndarray:
    """``a`` as float64 of ``ndim`` axes ending in 4×4, or a ValueError naming it."""
    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name} must be an array of numbers: {e}") from None
    if a.ndim != ndim or a.shape[-2:] != (4, 4):
        raise ValueError(f"{name} has shape {a.shape}, expected {expected}")
    return a


def geodesic_distance(a, b) -> float:
    """The paper's geodesic distance ``sqrt(|Log(RᵀR̂)|² + |t̂ − t|²)`` between two
    poses given as 4×4 homogeneous matrices (radians and metres)."""
    a, b = _matrices("a", a, "(4, 4)", 2), _matrices("b", b, "(4, 4)", 2)
    return _native.geodesic_distance(a.ravel().tolist(), b.ravel().tolist())


def trajectory_distance(a, b) -> float:
    """The paper's Table 2 metric between two trajectories ``[steps, arms, 4, 4]``
    (e.g. ``info["ee_poses"]`` stacked from reset on): time-aligned, the shorter
    padded with its last poses, averaged over steps and arms."""
    a = _matrices("a", a, "(steps, arms, 4, 4)", 4)
    b = _matrices("b", b, "(steps, arms, 4, 4)", 4)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a has {a.shape[1]} arms and b has {b.shape[1]}")
    return _native.trajectory_distance(a.ravel().tolist(), a.shape[0], b.ravel().tolist(), b.shape[0], a.shape[1])
