"""diagrams.vector.BatchedVectorEnv: N envs over W worker processes, the same envs as gymnasium's sync vector env."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv

import diagrams
from diagrams.envs import make_vector_env
from diagrams.tasks import default_config
from diagrams.vector import BatchedVectorEnv, join_infos, split


def assert_same(a, b, where="info"):
    """Equal structure (key order included), dtypes and values (NaN-safe, bit for bit for floats)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), (where, list(a), list(b))
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, (where, a, b)
        if a.dtype == object:
            for x, y in zip(a, b):
                assert_same(x, y, where)
        else:
            assert a.tobytes() == b.tobytes(), (where, a, b)
    else:
        assert type(a) is type(b) and (a == b or (a != a and b != b)), (where, a, b)


class _Vector:
    """Just enough of a VectorEnv to run gymnasium's own _add_info."""

    _add_info = VectorEnv._add_info

    def __init__(self, num_envs):
        self.num_envs = num_envs

    def add(self, infos):
        joined = {}
        for index, info in enumerate(infos):
            joined = self._add_info(joined, info, index)
        return joined


def test_split_gives_contiguous_blocks_of_near_equal_size():
    assert split(5, 2) == [range(0, 3), range(3, 5)]
    assert split(8, 2) == [range(0, 4), range(4, 8)]
    assert split(3, 3) == [range(0, 1), range(1, 2), range(2, 3)]
    for bad in (0, 4):
        with pytest.raises(ValueError, match="workers"):
            split(3, bad)


def test_join_infos_builds_what_gymnasium_builds_env_by_env():
    rng = np.random.default_rng(0)
    for trial in range(200):
        n = int(rng.integers(1, 7))
        infos = []
        for _ in range(n):
            info = {}
            if rng.uniform() < 0.8:
                info["success"] = bool(rng.uniform() < 0.5)
            if rng.uniform() < 0.7:
                info["distance"] = float(rng.normal())
            if rng.uniform() < 0.5:
                info["goal"] = rng.normal(size=3)
            if rng.uniform() < 0.3:
                info["episode_score"] = float(rng.uniform())
            if rng.uniform() < 0.3:
                info["final_obs"] = rng.normal(size=3).astype(np.float32)
                info["final_info"] = {"success": bool(rng.uniform() < 0.5), "goal": rng.normal(size=3)}
            if rng.uniform() < 0.2:
                info["label"] = "text"
            infos.append(info)
        sizes = [len(block) for block in split(n, int(rng.integers(1, n + 1)))]
        starts = np.cumsum([0] + sizes)
        parts = [_Vector(size).add(infos[start : start + size]) for start, size in zip(starts, sizes)]
        assert_same(join_infos(parts, sizes), _Vector(n).add(infos), f"trial {trial}")


def short_episodes():
    return replace(default_config("psm-reach"), max_episode_steps=7)


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_batched_vector_env_steps_exactly_as_the_sync_vector_env(autoreset_mode):
    """3 envs over 2 workers against gymnasium's SyncVectorEnv of the same envs: the same observations,
    rewards, flags and infos, through several episode ends (7-step episodes)."""
    config = short_episodes()
    kwargs = {"mode": "kinematic", "config": config, "max_episode_steps": config.max_episode_steps}
    sync = SyncVectorEnv(
        [lambda: gym.make("dvrk/PsmReach-v0", **kwargs)] * 3, autoreset_mode=autoreset_mode, copy=False
    )
    batched = make_vector_env("psm-reach", 3, autoreset_mode=autoreset_mode, workers=2, mode="kinematic", config=config)
    try:
        assert isinstance(batched, BatchedVectorEnv) and batched.blocks == [range(0, 2), range(2, 3)]
        assert batched.metadata["autoreset_mode"] == autoreset_mode
        assert batched.single_action_space == sync.single_action_space
        assert batched.observation_space == sync.observation_space and batched.action_space == sync.action_space
        expected, got = sync.reset(seed=5), batched.reset(seed=5)
        assert_same(got[0], expected[0], "reset observations")
        assert_same(got[1], expected[1], "reset info")
        assert batched.observation_space.contains(got[0])
        rng = np.random.default_rng(1)
        ends = 0
        for step in range(20):
            actions = rng.uniform(-1.5, 1.5, (3, 3)).astype(np.float32)  # some beyond the bound: clipped
            expected, got = sync.step(actions), batched.step(actions)
            for name, a, b in zip(("observations", "rewards", "terminated", "truncated", "info"), got, expected):
                assert_same(a, b, f"step {step} {name}")
            ends += int(np.sum(got[2] | got[3]))
        assert ends >= 6
    finally:
        sync.close()
        batched.close()


def test_batched_vector_env_api_masked_reset_attributes_errors_and_close():
    config = short_episodes()
    vector = make_vector_env("dvrk/PsmReach-v0", 3, workers=3, config=config)
    try:
        observations, _ = vector.reset(seed=[1, 2, 3])
        for index, seed in enumerate((1, 2, 3)):  # env i is the registered env reset with its seed
            single, _ = gym.make("dvrk/PsmReach-v0").reset(seed=seed)
            np.testing.assert_array_equal(observations[index], single)
        again, info = vector.reset(seed=[None, 9, None], options={"reset_mask": np.array([False, True, False])})
        np.testing.assert_array_equal(again[[0, 2]], observations[[0, 2]])
        np.testing.assert_array_equal(again[1], gym.make("dvrk/PsmReach-v0").reset(seed=9)[0])
        assert info["_success"].tolist() == [False, True, False]
        assert vector.get_attr("task_name") == ("psm-reach",) * 3
        vector.set_attr("tag", [1, 2, 3])
        assert vector.call("get_wrapper_attr", "tag") == (1, 2, 3)
        with pytest.raises(ValueError, match="action: expected shape"):
            vector.step(np.zeros((3, 4), dtype=np.float32))
        stepped = vector.step(vector.action_space.sample())  # the workers still answer after an error
        assert stepped[0].shape == (3, 3)
        episodes = gym.wrappers.vector.RecordEpisodeStatistics(vector)  # a gymnasium vector wrapper on top
        episodes.reset(seed=0)
        for _ in range(config.max_episode_steps):
            *_, info = episodes.step(np.zeros((3, 3), dtype=np.float32))
        assert info["_episode"].all() and info["episode"]["l"].tolist() == [config.max_episode_steps] * 3
    finally:
        vector.close()
    assert vector.closed
    with pytest.raises(gym.error.ClosedEnvironmentError):
        vector.step(np.zeros((3, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="workers: expected an integer from 1 to num_envs"):
        make_vector_env("psm-reach", 2, workers=3)
    with pytest.raises(ValueError, match="workers: only with vectorization_mode 'async'"):
        make_vector_env("psm-reach", 2, "sync", workers=1)
    assert diagrams.ENV_IDS["psm-reach"] == "dvrk/PsmReach-v0"
