"""Stable-baselines3 SAC from scratch, online, on a task's registered (normalised) gymnasium env: the
experiments' from-scratch learner `sac-sb3`, and a check that the envs work with the ecosystem as they are.

`run_sb3_sac(task_name, episodes, seed, task_config=None)` returns one record per episode, the fields of
`diagrams.runner.EpisodeRecord` (episode, score, success, steps, episode_return, wall_seconds) that
`run_episodes` records for the other methods, with the same episode protocol:

* episode i is reset with seed ``seed * 100_003 + i`` (as `run_episodes` does), so method k and SAC see the
  same goals; SB3 seeds its networks, its random warm-up actions and its sampling with `seed`;
* score by `diagrams.runner.episode_score` (success for PSM / ECM static, fraction of successful steps
  for ECM active), success = score >= 0.9 for fraction tasks and score == 1 otherwise;
* steps are real env steps; episode_return is the sum of the *physical* rewards (info['reward_physical']),
  in the units the other methods' returns are in; wall_seconds includes SAC's gradient steps.

Hyper-parameters (`SAC_HYPERPARAMETERS`): the paper's Table 3 sizes of its SAC (the MBPO actor and
critics): actor and critics 256x256 (ReLU), batch 128, gamma 0.99, tau 0.005, entropy 'auto'; the rest are
SB3's defaults: learning rate 3e-4 (actor, critics and entropy coefficient), replay buffer 1e6, one
gradient step per env step, entropy coefficient learnt (initial 1.0) towards SB3's target entropy
'auto' = -action_dim, and SB3's warm-up of 100 uniformly random actions (learning_starts). Fixed before any
comparison, not tuned. `overrides` replaces any of them (tests: a short run).

With ``her=True`` (the control ``sac-her-sb3``, PSM tasks only) the same SAC learns on the task's
goal-conditioned view (`diagrams.goal_env`: sparse reward, goals relabelled) with SB3's ``HerReplayBuffer``
at the HER paper's and SB3's defaults, ``HER_HYPERPARAMETERS``: 4 relabelled goals per transition, drawn
from the goals achieved later in the same episode ('future'); SB3's ``MultiInputPolicy``, the same sizes;
the random warm-up lasts one full episode (``learning_starts`` = max_episode_steps), because the buffer
samples only from finished episodes.

With ``grasped_starts=True`` (the controls ``sac-sb3-grasped-starts``, ``sac-her-sb3-grasped-starts``, grasp
tasks only) every second training episode starts from the oracle's grasp (`diagrams.grasped_starts`). The
run's `episodes` are the others, from the task's own start (env episodes 0, 2, 4, ...: seeds
``seed * 100_003 + 2k``); each one's steps and wall time also hold the aided episode before it, oracle steps
included, so the step counts are every env step the learner cost.

stable-baselines3 is an optional extra (``pip install 'dvrk-sf[sb3]'``), imported only when a run starts.
"""

from __future__ import annotations

import time

import gymnasium as gym

from diagrams.runner import EPISODE_SEED_STRIDE, EpisodeRecord, episode_score

SAC_HYPERPARAMETERS = {
    "learning_rate": 3e-4,
    "buffer_size": 1_000_000,
    "batch_size": 128,
    "gamma": 0.99,
    "tau": 0.005,
    "ent_coef": "auto",
    "target_entropy": "auto",
    "train_freq": 1,
    "gradient_steps": 1,
    "learning_starts": 100,
    "policy_kwargs": {"net_arch": {"pi": [256, 256], "qf": [256, 256]}},
}
HER_HYPERPARAMETERS = {"n_sampled_goal": 4, "goal_selection_strategy": "future"}


def require_sb3():
    """The stable_baselines3 module, or ImportError naming the extra that installs it."""
    try:
        import stable_baselines3
    except ModuleNotFoundError as error:
        if error.name is None or error.name.split(".")[0] != "stable_baselines3":
            raise
        raise ImportError(
            "stable-baselines3 is not installed: it is the optional extra 'sb3' of dvrk-sf "
            "(pip install 'dvrk-sf[sb3]')",
            name="stable_baselines3",
        ) from None
    return stable_baselines3


class EpisodeSeeds(gym.Wrapper):
    """Resets episode i (counted from the first reset) with seed `seed * 100_003 + i` whatever reset is given,
    the seeds `diagrams.runner.run_episodes` gives every other method."""

    def __init__(self, env, seed: int):
        super().__init__(env)
        self.base = int(seed) * EPISODE_SEED_STRIDE
        self.episodes = 0

    def reset(self, *, seed=None, options=None):
        episode_seed = self.base + self.episodes
        self.episodes += 1
        return self.env.reset(seed=episode_seed, options=options)


def make_env(task_name: str, seed: int, task_config=None, goal_conditioned: bool = False, grasped_starts: bool = False):
    """The registered, normalised env of `task_name` under `task_config`, with the episode seeds above;
    `goal_conditioned`: its `diagrams.goal_env.GoalConditionedEnv` view; `grasped_starts`: every second
    episode from the oracle's grasp (`diagrams.grasped_starts.GraspedStarts`)."""
    import diagrams

    if task_name not in diagrams.ENV_IDS:
        raise ValueError(f"task_name: expected one of {tuple(diagrams.ENV_IDS)}, got {task_name!r}")
    options = (
        {} if task_config is None else {"config": task_config, "max_episode_steps": int(task_config.max_episode_steps)}
    )
    env = EpisodeSeeds(gym.make(diagrams.ENV_IDS[task_name], **options), seed)
    if grasped_starts:
        from diagrams.grasped_starts import GraspedStarts

        env = GraspedStarts(env)
    if goal_conditioned:
        from diagrams.goal_env import GoalConditionedEnv

        env = GoalConditionedEnv(env)
    return env


def run_sb3_sac(
    task_name: str,
    episodes: int,
    seed: int,
    task_config=None,
    on_episode=None,
    overrides: dict | None = None,
    torch_threads: int | None = 1,
    her: bool = False,
    grasped_starts: bool = False,
) -> list[dict]:
    """Train SB3 SAC online for `episodes` episodes of `task_name` (config `task_config`, default the
    task's); returns one `EpisodeRecord.as_dict()` per episode. `on_episode(record)` is called with each
    EpisodeRecord as it ends (progress); `overrides` updates SAC_HYPERPARAMETERS; `her`: on the
    goal-conditioned view with hindsight replay, `grasped_starts`: every second episode aided (module
    docstring). torch runs on `torch_threads` threads during the run (None: as set), 1 like `method_job`: the
    batches are too small for more to help, and more threads contend with the env and other processes on a
    small machine."""
    stable_baselines3 = require_sb3()
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: expected a positive integer, got {episodes!r}")
    unknown = sorted(set(overrides or {}) - set(SAC_HYPERPARAMETERS))
    if unknown:
        raise ValueError(
            f"overrides: unknown SAC hyper-parameters {unknown}; expected keys of {sorted(SAC_HYPERPARAMETERS)}"
        )
    env = make_env(task_name, seed, task_config, goal_conditioned=her, grasped_starts=grasped_starts)
    spec = env.unwrapped.task_spec
    fraction = spec.score == "fraction"

    class EpisodeRecorder(BaseCallback):
        """Builds the episode records from the single env's step infos; stops training after `episodes`.
        An aided episode (grasped starts) is not recorded: its steps go to the next recorded one."""

        def __init__(self):
            super().__init__()
            self.records: list[EpisodeRecord] = []
            self.aid_steps, self.started = 0, time.perf_counter()
            self._new_episode()

        def _new_episode(self):
            self.successes, self.total = [], 0.0

        def _on_step(self) -> bool:
            info, done = self.locals["infos"][0], bool(self.locals["dones"][0])
            self.successes.append(bool(info.get("success", False)))
            self.total += float(info["reward_physical"])
            if not done:
                return True
            if info.get("aided", False):
                self.aid_steps += len(self.successes) + int(info["oracle_steps"])
                self._new_episode()
                return True
            score = episode_score(spec, self.successes, info)
            record = EpisodeRecord(
                episode=len(self.records),
                score=score,
                success=score >= (0.9 if fraction else 1.0),
                steps=len(self.successes) + self.aid_steps + int(info.get("oracle_steps", 0)),
                episode_return=self.total,
                wall_seconds=time.perf_counter() - self.started,
            )
            self.records.append(record)
            if on_episode is not None:
                on_episode(record)
            self.aid_steps, self.started = 0, time.perf_counter()
            self._new_episode()
            return len(self.records) < episodes

    hyperparameters = {**SAC_HYPERPARAMETERS, **(overrides or {})}
    threads = torch.get_num_threads()
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    try:
        if her:
            from stable_baselines3 import HerReplayBuffer

            if "learning_starts" not in (overrides or {}):
                hyperparameters["learning_starts"] = max(hyperparameters["learning_starts"], spec.max_episode_steps)

            hyperparameters.update(replay_buffer_class=HerReplayBuffer, replay_buffer_kwargs=dict(HER_HYPERPARAMETERS))
        policy = "MultiInputPolicy" if her else "MlpPolicy"
        model = stable_baselines3.SAC(policy, env, seed=int(seed), device="cpu", verbose=0, **hyperparameters)
        recorder = EpisodeRecorder()
        # At most `episodes` full-length episodes (and as many aided ones); the recorder stops SAC at the end.
        per_record = 2 if grasped_starts else 1
        model.learn(total_timesteps=per_record * episodes * spec.max_episode_steps, callback=recorder)
    finally:
        torch.set_num_threads(threads)
        env.close()
    if len(recorder.records) != episodes:
        raise RuntimeError(f"run_sb3_sac: expected {episodes} episodes, SB3 ran {len(recorder.records)}")
    return [record.as_dict() for record in recorder.records]
