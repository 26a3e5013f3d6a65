"""diagrams.envs.vector.BatchedVectorEnv: N envs over W worker processes, the same envs as gymnasium's sync vector env."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import diagrams
from diagrams.envs import make_vector_env
from diagrams.envs.vector import BatchedVectorEnv, receive_soon, split
from diagrams.tasks import default_config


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


def test_split_gives_contiguous_blocks_of_near_equal_size():
    assert split(5, 2) == [range(0, 3), range(3, 5)]
    assert split(8, 2) == [range(0, 4), range(4, 8)]
    assert split(3, 3) == [range(0, 1), range(1, 2), range(2, 3)]
    for bad in (0, 4):
        with pytest.raises(ValueError, match="workers"):
            split(3, bad)


def test_receive_soon_gets_messages_sent_within_and_after_its_polling():
    import multiprocessing
    import threading

    ours, theirs = multiprocessing.Pipe()
    theirs.send("ready")
    assert receive_soon(ours, 0.01) == "ready"
    late = threading.Timer(0.05, theirs.send, args=("late",))  # after the polling: the blocking read gets it
    late.start()
    assert receive_soon(ours, 0.001) == "late"
    late.join()
    ours.close()
    theirs.close()


class TinyEnv(gym.Env):
    """The spaces of the cheap test envs below."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)


class CountingEnv(TinyEnv):
    """A TinyEnv that counts its steps, observes zeros and never ends; subclasses give the infos."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.steps = 0
        return np.zeros(2, dtype=np.float32), self.reset_info()

    def step(self, action):
        self.steps += 1
        return np.zeros(2, dtype=np.float32), 0.0, False, False, self.step_info(action)

    def reset_info(self) -> dict:
        return {}

    def step_info(self, action) -> dict:
        raise NotImplementedError


class InfoZoo(TinyEnv):
    """A cheap env whose infos vary in keys and value types (Python and numpy scalars, arrays of several
    dtypes, numpy bools, nested dicts, objects), with random episode ends."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._observation(), {"start": True, "seed": -1 if seed is None else seed}

    def step(self, action):
        rng = self.np_random
        info = {"distance": float(rng.normal()), "success": bool(rng.uniform() < 0.5)}
        if rng.uniform() < 0.9:
            info["goal"] = rng.normal(size=3)
        if rng.uniform() < 0.9:
            info["score"] = np.float32(rng.normal())
        if rng.uniform() < 0.9:
            info["count"] = int(rng.integers(0, 5))
        if rng.uniform() < 0.9:
            info["pixels"] = rng.integers(0, 255, (2, 2)).astype(np.uint8)
        if rng.uniform() < 0.05:
            info["flag"] = np.bool_(True)  # not an np.number: gymnasium batches it as an object
        if rng.uniform() < 0.05:
            info["nested"] = {"a": float(rng.normal())}
        ended, cut = bool(rng.uniform() < 0.1), bool(rng.uniform() < 0.05)
        return self._observation(), float(action[0]) + 0.5, ended, cut, info

    def _observation(self):
        return self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("num_envs, workers, spin_s", [(1, 1, 0.002), (3, 2, 0.002), (5, 5, 0.0), (7, 3, 0.0)])
def test_batched_vector_env_matches_sync_on_varied_infos(autoreset_mode, num_envs, workers, spin_s):
    """Both ways of joining infos (key by key, and gymnasium's _add_info when the envs' infos differ)
    against SyncVectorEnv, over a few hundred steps of varied infos and episode ends, with and without
    polling the pipes."""
    sync = SyncVectorEnv([InfoZoo] * num_envs, autoreset_mode=autoreset_mode)
    batched = BatchedVectorEnv([InfoZoo] * num_envs, workers, autoreset_mode=autoreset_mode, spin_s=spin_s)
    try:
        for a, b in zip(batched.reset(seed=3), sync.reset(seed=3)):
            assert_same(a, b, "reset")
        rng = np.random.default_rng(0)
        for step in range(300):
            actions = rng.uniform(-1.0, 1.0, (num_envs, 1)).astype(np.float32)
            for name, a, b in zip(
                ("obs", "reward", "terminated", "truncated", "info"), batched.step(actions), sync.step(actions)
            ):
                assert_same(a, b, f"step {step} {name}")
        mask = np.zeros(num_envs, dtype=bool)
        mask[-1] = True
        for a, b in zip(
            batched.reset(seed=[7] * num_envs, options={"reset_mask": mask}),
            sync.reset(seed=[7] * num_envs, options={"reset_mask": mask.copy()}),
        ):
            assert_same(a, b, "masked reset")
    finally:
        sync.close()
        batched.close()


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
    with pytest.raises(ValueError, match="spin_s: only with `workers`"):
        make_vector_env("psm-reach", 2, spin_s=0.001)
    with pytest.raises(ValueError, match="spin_s: expected seconds >= 0"):
        BatchedVectorEnv([InfoZoo], 1, spin_s=-1.0)
    assert diagrams.ENV_IDS["psm-reach"] == "dvrk/PsmReach-v0"


def test_batched_vector_env_raises_when_a_worker_dies_instead_of_waiting():
    vector = BatchedVectorEnv([InfoZoo] * 2, 2, spin_s=0.0)
    try:
        vector.reset(seed=0)
        vector._processes[1].kill()
        vector._processes[1].join()
        with pytest.raises(RuntimeError, match=r"BatchedVectorEnv-envs1-1, .* envs 1-1, has ended \(exit code -9\)"):
            vector.step(np.zeros((2, 1), dtype=np.float32))
    finally:
        vector.close(terminate=True)


def test_batched_vector_env_works_with_the_spawn_start_method():
    sync = SyncVectorEnv([InfoZoo] * 3)
    batched = BatchedVectorEnv([InfoZoo] * 3, 2, context="spawn")
    try:
        for a, b in zip(batched.reset(seed=1), sync.reset(seed=1)):
            assert_same(a, b, "reset")
        for step in range(30):
            actions = np.full((3, 1), 0.1 * (step % 5), dtype=np.float32)
            for a, b in zip(batched.step(actions), sync.step(actions)):
                assert_same(a, b, f"step {step}")
    finally:
        sync.close()
        batched.close()


class FailOnLargeAction(CountingEnv):
    """An action > 0.5 makes the step raise (after counting it); else the info is `counted_info()`, {'steps': n}."""

    def step_info(self, action) -> dict:
        if action[0] > 0.5:
            raise ValueError("asked to fail")
        return self.counted_info()

    def counted_info(self) -> dict:
        return {"steps": self.steps}


class LayoutChange(FailOnLargeAction):
    """Info {'a'} on the first step, {'a', 'b'} after; fails as FailOnLargeAction does."""

    def counted_info(self) -> dict:
        return {"a": 1.0} if self.steps < 2 else {"a": 1.0, "b": 2.0}


def test_a_layout_sent_in_a_step_that_another_block_fails_is_kept():
    vector = BatchedVectorEnv([LayoutChange] * 2, 2)
    try:
        vector.reset(seed=0)
        assert list(vector.step(np.zeros((2, 1), dtype=np.float32))[4]) == ["a", "_a"]
        with pytest.raises(ValueError, match="asked to fail"):  # env 0 fails while env 1 sends its new layout
            vector.step(np.array([[1.0], [0.0]], dtype=np.float32))
        info = vector.step(np.zeros((2, 1), dtype=np.float32))[4]
        assert info["b"].tolist() == [2.0, 2.0] and info["_b"].tolist() == [True, True]
    finally:
        vector.close()


@pytest.mark.parametrize(
    "task, autoreset_mode",
    [
        ("psm-gauze-retrieve", AutoresetMode.SAME_STEP),
        ("psm-needle-pick", AutoresetMode.NEXT_STEP),
        ("psm-reach-around", AutoresetMode.NEXT_STEP),
        ("ecm-active", AutoresetMode.NEXT_STEP),
    ],
)
def test_shared_diagram_blocks_step_exactly_as_the_sync_vector_env(task, autoreset_mode):
    """4 kinematic envs over 2 processes, each block of 2 stepped in one shared diagram, against SyncVectorEnv:
    the same results bit for bit through resets at different times of the shared clock (7-step episodes)."""
    config = replace(default_config(task), mode="kinematic", max_episode_steps=7)
    kwargs = {"config": config, "max_episode_steps": 7}
    env_id = diagrams.ENV_IDS[task]
    sync = SyncVectorEnv([lambda: gym.make(env_id, **kwargs)] * 4, autoreset_mode=autoreset_mode, copy=False)
    batched = make_vector_env(task, 4, autoreset_mode=autoreset_mode, workers=2, config=config)
    try:
        assert batched.shares_diagram
        for a, b in zip(batched.reset(seed=[3, 4, 5, 6]), sync.reset(seed=[3, 4, 5, 6])):
            assert_same(a, b, "reset")
        rng = np.random.default_rng(2)
        for step in range(17):
            actions = rng.uniform(-1.2, 1.2, batched.action_space.shape).astype(np.float32)
            for name, a, b in zip(
                ("obs", "reward", "terminated", "truncated", "info"), batched.step(actions), sync.step(actions)
            ):
                assert_same(a, b, f"step {step} {name}")
            if step == 9:  # one env reset on its own, mid-episode for the others
                mask = np.array([False, True, False, False])
                for a, b in zip(
                    batched.reset(seed=[0, 8, 0, 0], options={"reset_mask": mask}),
                    sync.reset(seed=[0, 8, 0, 0], options={"reset_mask": mask.copy()}),
                ):
                    assert_same(a, b, "masked reset")
    finally:
        sync.close()
        batched.close()


def test_shared_diagram_only_for_gym_make_kinematic_envs_and_only_when_asked():
    from diagrams.envs.shared_diagram import SharedDiagram, shareable

    kinematic = [gym.make("dvrk/PsmReach-v0", mode="kinematic") for _ in range(2)]
    assert shareable(kinematic) and not shareable(kinematic[:1])
    assert not shareable([gym.make("dvrk/PsmReach-v0", mode="multibody") for _ in range(2)])
    assert not shareable([gym.wrappers.RecordEpisodeStatistics(env) for env in kinematic])
    assert not shareable([gym.make("dvrk/EcmStaticTrack-v0", mode="kinematic", vision="rendered") for _ in range(2)])
    assert shareable([gym.make("dvrk/EcmStaticTrack-v0", mode="kinematic") for _ in range(2)])
    with pytest.raises(ValueError, match="envs: expected two or more gym.make envs of kinematic dvrk tasks"):
        SharedDiagram([gym.make("dvrk/PsmReach-v0", mode="multibody") for _ in range(2)])
    for shared, mode, expected in ((False, "kinematic", False), (True, "multibody", False)):
        vector = make_vector_env("psm-reach", 2, workers=1, mode=mode, shared_diagram=shared)
        try:
            assert vector.shares_diagram is expected
        finally:
            vector.close()
    with pytest.raises(ValueError, match="shared_diagram: expected True or False"):
        make_vector_env("psm-reach", 2, workers=1, shared_diagram="yes")
    with pytest.raises(ValueError, match="shared_diagram: only with `workers`"):
        make_vector_env("psm-reach", 2, shared_diagram=True)


def test_a_shared_diagram_checks_every_action_before_any_env_moves():
    from diagrams.envs.shared_diagram import SharedDiagram

    shared_envs = [gym.make("dvrk/PsmReach-v0", mode="kinematic") for _ in range(2)]
    alone = [gym.make("dvrk/PsmReach-v0", mode="kinematic") for _ in range(2)]
    shared = SharedDiagram(shared_envs)
    with pytest.raises(gym.error.ResetNeeded):
        shared.step([0], [np.zeros(3, dtype=np.float32)])
    for i in range(2):
        assert_same(shared_envs[i].reset(seed=i)[0], alone[i].reset(seed=i)[0], "reset")
    with pytest.raises(ValueError, match="action: expected finite values"):
        shared.step([0, 1], [np.full(3, 0.5, dtype=np.float32), np.full(3, np.nan, dtype=np.float32)])
    with pytest.raises(RuntimeError, match="steps in a shared diagram"):
        shared_envs[0].step(np.zeros(3, dtype=np.float32))
    actions = [np.array([0.3, -0.2, 0.1], dtype=np.float32), np.array([-0.5, 0.4, 0.0], dtype=np.float32)]
    for index, result in enumerate(shared.step([0, 1], actions)):
        for name, a, b in zip(
            ("obs", "reward", "terminated", "truncated", "info"), result, alone[index].step(actions[index])
        ):
            assert_same(a, b, f"env {index} {name}")


class ShapeShift(CountingEnv):
    """The same info keys and value types every step, but the array's dtype and shape alternate."""

    def reset_info(self) -> dict:
        return {"v": np.zeros(2, dtype=np.float32)}

    def step_info(self, action) -> dict:
        return {"v": np.full(3, self.steps, dtype=np.float64) if self.steps % 2 else np.full(2, self.steps, np.float32)}


def test_an_info_array_whose_dtype_and_shape_change_is_batched_as_the_sync_vector_env_does():
    sync = SyncVectorEnv([ShapeShift] * 4)
    batched = BatchedVectorEnv([ShapeShift] * 4, 2)
    try:
        for a, b in zip(batched.reset(seed=0), sync.reset(seed=0)):
            assert_same(a, b, "reset")
        for step in range(6):
            actions = np.zeros((4, 1), dtype=np.float32)
            for a, b in zip(batched.step(actions), sync.step(actions)):
                assert_same(a, b, f"step {step}")
    finally:
        sync.close()
        batched.close()


def broken_env():
    raise ValueError("this env cannot be built")


@pytest.mark.timeout(60)  # closing after the failure used to wait forever for the live worker
def test_batched_vector_env_raises_the_error_of_an_env_that_cannot_be_built_and_leaves_no_worker():
    import multiprocessing

    for env_fns in ([InfoZoo, broken_env], [broken_env, InfoZoo]):  # in a worker, then in this process
        before = len(multiprocessing.active_children())
        with pytest.raises(ValueError, match="this env cannot be built"):
            BatchedVectorEnv(env_fns, 2)
        assert len(multiprocessing.active_children()) == before
