"""Stable-baselines3 SAC from scratch, online, on a task's registered (normalised) gymnasium env: the
experiments' from-scratch learner `sac-sb3`, and a check that the envs work with the ecosystem as they are.

`run_sb3_sac(task_name, episodes, seed, task_config=None)` returns one record per episode, the fields of
`diagrams.learners.runner.EpisodeRecord` (episode, score, success, steps, episode_return, wall_seconds) that
`run_episodes` records for the other methods, with the same episode protocol:

* episode i is reset with seed ``seed * 100_003 + i`` (as `run_episodes` does), so method k and SAC see the
  same goals; SB3 seeds its networks, its random warm-up actions and its sampling with `seed`;
* score by `diagrams.learners.runner.episode_score` (success for PSM / ECM static, fraction of successful steps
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
goal-conditioned view (`diagrams.envs.goal`: sparse reward, goals relabelled) with SB3's ``HerReplayBuffer``
at the HER paper's and SB3's defaults, ``HER_HYPERPARAMETERS``: 4 relabelled goals per transition, drawn
from the goals achieved later in the same episode ('future'); SB3's ``MultiInputPolicy``, the same sizes;
the random warm-up lasts one full episode (``learning_starts`` = max_episode_steps), because the buffer
samples only from finished episodes.

With ``grasped_starts=True`` (the controls ``sac-sb3-grasped-starts``, ``sac-her-sb3-grasped-starts``, grasp
tasks only) every second training episode starts from the oracle's grasp (`diagrams.learners.grasped_starts`). The
run's `episodes` are the others, from the task's own start (env episodes 0, 2, 4, ...: seeds
``seed * 100_003 + 2k``); each one's steps and wall time also hold the aided episode before it, oracle steps
included, so the step counts are every env step the learner cost. With ``jump_start`` (the controls
``sac-her-sb3-jump-start-*``, reach tasks) every second episode is rolled in by a guide's path instead
(`diagrams.learners.jump_start`), recorded and counted the same way.

With `progress_path` a run is resumable: every `progress_every` recorded episodes it writes its whole state
there atomically (SB3's model with its optimisers and entropy coefficient, the replay buffer, the recorded
episodes, the torch / numpy / Python / action-space random states and the env's reset counters), between two
env steps, once the episode's last transition is stored and learnt from (about 100 MB at the default buffer
size, which SB3 stores whole). A run given a path that holds such a state goes on from it and yields the
records an uninterrupted run would (wall times aside); a state made by another run (task, seed, episodes,
variant, task config or hyper-parameters differ) is refused with a message naming the field. The sweep gives
method jobs a work folder for it (`diagrams.experiments.sweep`), so an interrupted `compare` resumes a long learner run
from its last saved episode.

With `policy_path` the trained policy is saved there at the end (SB3's zip: networks and optimisers, no
replay buffer; `compare` leaves it in each learner job's run folder), and `evaluate_sb3_policy` runs such a
policy on episodes from reset seeds apart from every training seed, with its mean action or sampling as in
training (`dvrk-sf evaluate`).

stable-baselines3 is an optional extra (``pip install 'dvrk-sf[sb3]'``), imported only when a run starts.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
import pathlib
import random
import sys
import time
from importlib import import_module

import gymnasium as gym
import numpy as np

from diagrams.learners.runner import EPISODE_SEED_STRIDE, EpisodeRecord, episode_score, episode_success
from diagrams.tasks.registry import get_task
from sf_policy.threads import pin_native_threads

# Modules that moved since a saved run or policy was written: SB3's pickles inside name the class by module.
MOVED_MODULES = {"diagrams.prior_buffer": "diagrams.learners.prior_buffer"}


@contextlib.contextmanager
def earlier_module_names():
    """Unpickle under the module names of MOVED_MODULES as well, so a file saved before a move still loads."""
    added = [old for old in MOVED_MODULES if old not in sys.modules]
    for old in added:
        sys.modules[old] = import_module(MOVED_MODULES[old])
    try:
        yield
    finally:
        for old in added:
            sys.modules.pop(old, None)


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
PROGRESS_FILE = "sb3-progress.pt"
PROGRESS_FORMAT = 2
POLICY_FILE = "sb3-policy.zip"
# Read whole into memory before loading: a 256x256 policy with its optimisers is a few MB, a state with the
# default 1e6-transition buffer a few hundred.
POLICY_BYTES = 1 << 28
PROGRESS_BYTES = 1 << 33
# Evaluation resets episode i with seed 97 * 100_003 + i: apart from the training episodes of every run
# whose seed is below 97 (training seeds seed * 100_003 + i, i < 100_003).
EVALUATION_SEED = 97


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
    the seeds `diagrams.learners.runner.run_episodes` gives every other method."""

    def __init__(self, env, seed: int):
        super().__init__(env)
        self.base = int(seed) * EPISODE_SEED_STRIDE
        self.resets = 0

    def reset(self, *, seed=None, options=None):
        episode_seed = self.base + self.resets
        self.resets += 1
        return self.env.reset(seed=episode_seed, options=options)


class ResetCounters(gym.Wrapper):
    """The outermost wrapper of a learner's env: before each reset it notes the reset counters of the wrappers
    below it that have one (EpisodeSeeds, GraspedStarts; a JumpStart's whole curriculum state), which a resumed
    run restores so that its first reset repeats the one that began the episode its saved state stopped before."""

    def __init__(self, env):
        from diagrams.learners.grasped_starts import GraspedStarts
        from diagrams.learners.jump_start import JumpStart

        super().__init__(env)
        self.counted, inner = [], env
        while isinstance(inner, gym.Wrapper):
            if isinstance(inner, (EpisodeSeeds, GraspedStarts, JumpStart)):
                self.counted.append(inner)
            inner = inner.env
        self.before_last_reset = self.counts()

    def counts(self) -> list:
        return [
            wrapper.resume_state() if hasattr(wrapper, "resume_state") else wrapper.resets for wrapper in self.counted
        ]

    def reset(self, *, seed=None, options=None):
        self.before_last_reset = self.counts()
        return self.env.reset(seed=seed, options=options)

    def restore(self, counts) -> None:
        if len(counts) != len(self.counted):
            raise ValueError(f"reset counters: expected {len(self.counted)}, got {len(counts)}")
        for wrapper, count in zip(self.counted, counts):
            if hasattr(wrapper, "restore_state"):
                wrapper.restore_state(count)
            else:
                wrapper.resets = int(count)


def make_env(
    task_name: str,
    seed: int | None,
    task_config=None,
    goal_conditioned: bool = False,
    grasped_starts: bool = False,
    jump_start: dict | None = None,
):
    """The registered, normalised env of `task_name` under `task_config`, with the episode seeds above (None:
    reset with the seeds given, for episodes apart from a run's own);
    `goal_conditioned`: its `diagrams.envs.goal.GoalConditionedEnv` view; `grasped_starts`: every second
    episode from the oracle's grasp (`diagrams.learners.grasped_starts.GraspedStarts`); `jump_start` ({'kind':
    one of diagrams.learners.jump_start.GUIDE_KINDS, 'data', 'adl', 'skills'}): every second episode rolled in
    by that guide (`diagrams.learners.jump_start.JumpStart`)."""
    if grasped_starts and jump_start is not None:
        raise ValueError("jump_start: one aid at a time (grasped_starts is set too)")
    import diagrams

    if task_name not in diagrams.ENV_IDS:
        raise ValueError(f"task_name: expected one of {tuple(diagrams.ENV_IDS)}, got {task_name!r}")
    options = (
        {} if task_config is None else {"config": task_config, "max_episode_steps": int(task_config.max_episode_steps)}
    )
    env = gym.make(diagrams.ENV_IDS[task_name], **options)
    if seed is not None:
        env = EpisodeSeeds(env, seed)
    if grasped_starts:
        from diagrams.learners.grasped_starts import GraspedStarts

        env = GraspedStarts(env)
    if jump_start is not None:
        from diagrams.learners.jump_start import JumpStart, make_guide

        guide = make_guide(
            jump_start["kind"],
            env.unwrapped.task_entry,
            env.unwrapped.task_spec,
            0 if seed is None else seed,
            jump_start.get("data"),
            jump_start.get("adl"),
            jump_start.get("skills"),
        )
        env = JumpStart(env, guide, 0 if seed is None else seed)
    if goal_conditioned:
        from diagrams.envs.goal import GoalConditionedEnv

        env = GoalConditionedEnv(env)
    return ResetCounters(env)


def _plain(value):
    """`value` as JSON would give it back (a task config's dataclass as its fields), to compare run keys."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    return json.loads(json.dumps(value, sort_keys=True, default=repr))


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
    progress_path=None,
    progress_every: int = 50,
    policy_path=None,
    prior: dict | None = None,
    stats: dict | None = None,
    jump_start: dict | None = None,
) -> list[dict]:
    """Train SB3 SAC online for `episodes` episodes of `task_name` (config `task_config`, default the
    task's); returns one `EpisodeRecord.as_dict()` per episode. `on_episode(record)` is called with each
    EpisodeRecord as it ends (progress); `overrides` updates SAC_HYPERPARAMETERS; `her`: on the
    goal-conditioned view with hindsight replay, `grasped_starts`: every second episode aided, `progress_path`:
    save the run's state there every `progress_every` episodes and resume from it, `policy_path`: save the
    trained policy there at the end (module docstring); `prior` (with `her`): {'kind': one of
    diagrams.learners.adl_replay.PRIOR_KINDS, 'data': its ReplayData, 'adl', 'skills': the run's data choice,
    optionally 'transitions': its size (default diagrams.learners.adl_replay.PRIOR_TRANSITIONS)}, a frozen
    prior buffer that gives half of every batch (`diagrams.learners.prior_buffer`), whose summary (episodes, successes,
    env steps it cost) goes into `stats`; `jump_start` ({'kind': 'replay' | 'scripted', 'data', 'adl', 'skills'}):
    every second episode rolled in by that guide on a shrinking curriculum and not recorded
    (`diagrams.learners.jump_start`), its final stage in `stats`. torch runs on `torch_threads` threads during the run (None: as set), 1 like `method_job`: the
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
    if isinstance(progress_every, bool) or not isinstance(progress_every, int) or progress_every < 1:
        raise ValueError(f"progress_every: expected a positive integer, got {progress_every!r}")
    # A deep copy: SB3 adds keys to the policy_kwargs it is given, which would change later runs' keys.
    hyperparameters = copy.deepcopy({**SAC_HYPERPARAMETERS, **(overrides or {})})
    run_key = _plain(
        {
            "task": task_name,
            "seed": int(seed),
            "episodes": int(episodes),
            "her": bool(her),
            "grasped_starts": bool(grasped_starts),
            "task_config": task_config,
            "hyperparameters": hyperparameters,
            "prior": _prior_key(task_name, prior),
        }
    )
    if jump_start is not None:
        run_key["jump_start"] = _prior_key(task_name, jump_start)
    if not her:  # the dense reward's gain (the goal view's sparse reward has none)
        from diagrams.envs.task_env import REWARD_SCALE

        run_key["reward_scale"] = REWARD_SCALE
    saved = None if progress_path is None else load_progress(progress_path, run_key)
    env = make_env(
        task_name, seed, task_config, goal_conditioned=her, grasped_starts=grasped_starts, jump_start=jump_start
    )
    spec = env.unwrapped.task_spec

    class EpisodeRecorder(BaseCallback):
        """Builds the episode records from the single env's step infos; stops training after `episodes`.
        An aided episode (grasped starts) is not recorded: its steps go to the next recorded one."""

        def __init__(self):
            super().__init__()
            self.records: list[EpisodeRecord] = []
            self.aid_steps, self.started = 0, time.perf_counter()
            self.save_due = False
            self._new_episode()

        def _on_rollout_start(self) -> None:
            # Between two env steps: the last episode's final transition is stored and trained on.
            if self.save_due:
                save_progress(progress_path, run_key, self.model, self, env)
                self.save_due = False

        def _new_episode(self):
            self.successes, self.total = [], 0.0

        def _on_step(self) -> bool:
            info, done = self.locals["infos"][0], bool(self.locals["dones"][0])
            self.successes.append(bool(info.get("success", False)))
            self.total += float(info["reward_physical"])
            if not done:
                return True
            if info.get("aided", False):
                self.aid_steps += len(self.successes) + int(info["aid_steps"])
                self._new_episode()
                return True
            score = episode_score(spec, self.successes, info)
            record = EpisodeRecord(
                episode=len(self.records),
                score=score,
                success=episode_success(spec, score),
                steps=len(self.successes) + self.aid_steps + int(info.get("aid_steps", 0)),
                episode_return=self.total,
                wall_seconds=time.perf_counter() - self.started,
                solver_failure="solver_failure" in info,
            )
            self.records.append(record)
            if on_episode is not None:
                on_episode(record)
            self.aid_steps, self.started = 0, time.perf_counter()
            self._new_episode()
            self.save_due = progress_path is not None and len(self.records) % progress_every == 0
            return len(self.records) < episodes

    threads = torch.get_num_threads()
    if torch_threads is not None:
        pin_native_threads(int(torch_threads))
    try:
        if her:
            from stable_baselines3 import HerReplayBuffer

            if "learning_starts" not in (overrides or {}):
                hyperparameters["learning_starts"] = max(hyperparameters["learning_starts"], spec.max_episode_steps)

            buffer_class = HerReplayBuffer
            if prior is not None:
                from diagrams.learners.prior_buffer import PriorMixedHerBuffer as buffer_class
            hyperparameters.update(replay_buffer_class=buffer_class, replay_buffer_kwargs=dict(HER_HYPERPARAMETERS))
        elif prior is not None:
            raise ValueError("prior: a prior buffer needs the goal-conditioned learner (her=True)")
        policy = "MultiInputPolicy" if her else "MlpPolicy"
        recorder = EpisodeRecorder()
        if saved is None:
            collected = None if prior is None else _collect_prior(task_name, seed, task_config, prior)
            model = stable_baselines3.SAC(policy, env, seed=int(seed), device="cpu", verbose=0, **hyperparameters)
            if collected is not None:
                model.replay_buffer.attach_prior(collected)
        else:
            model = restore_progress(saved, env, recorder)
        if prior is not None and stats is not None:
            stats.update(model.replay_buffer.prior_summary)
        if on_episode is not None:
            for record in recorder.records:
                on_episode(record)
        # At most `episodes` full-length episodes (and as many aided ones); the recorder stops SAC at the end.
        per_record = 2 if grasped_starts or jump_start is not None else 1
        remaining = episodes - len(recorder.records)
        if remaining > 0:
            model.learn(
                total_timesteps=per_record * remaining * spec.max_episode_steps,
                callback=recorder,
                reset_num_timesteps=saved is None,
            )
        if jump_start is not None and stats is not None:
            from diagrams.learners.jump_start import JUMP_START_FRACTIONS, JumpStart

            aid = next(wrapper for wrapper in env.counted if isinstance(wrapper, JumpStart))
            stats.update({"jump_start_stage": int(aid.stage), "jump_start_stages": len(JUMP_START_FRACTIONS)})
    finally:
        torch.set_num_threads(threads)
        env.close()
    if len(recorder.records) != episodes:
        raise RuntimeError(f"run_sb3_sac: expected {episodes} episodes, SB3 ran {len(recorder.records)}")
    if policy_path is not None:
        save_policy(model, policy_path)
    return [record.as_dict() for record in recorder.records]


def _prior_key(task_name: str, prior: dict | None):
    """What identifies a run's prior in its run key: the kind and the data it resolves to."""
    if prior is None:
        return None
    data = prior.get("data")
    resolved = None if data is None else data.resolve(get_task(task_name), prior.get("adl"), prior.get("skills"))
    return {
        "kind": prior["kind"],
        "data": None if resolved is None else list(resolved),
        "transitions": prior.get("transitions"),
    }


def _collect_prior(task_name: str, seed: int, task_config, prior: dict):
    """The prior's episodes, executed in an env stack like the learner's, on seeds apart from its own."""
    from diagrams.learners.adl_replay import PRIOR_TRANSITIONS, prior_episodes

    prior_env = make_env(task_name, None, task_config, goal_conditioned=True)
    try:
        return prior_episodes(
            prior_env,
            prior["kind"],
            seed,
            prior.get("data"),
            run_adl=prior.get("adl"),
            run_skills=prior.get("skills"),
            transitions=prior.get("transitions") or PRIOR_TRANSITIONS,
        )
    finally:
        prior_env.close()


def save_policy(model, path) -> None:
    """SB3's zip of `model` (no replay buffer) at `path`, written atomically, with its signature beside it
    (`diagrams.signatures`: SB3's zip holds cloudpickles, so only signed ones are loaded)."""
    from diagrams.signatures import write_signed

    data = io.BytesIO()
    model.save(data)
    write_signed(path, data.getvalue())


def evaluate_sb3_policy(
    policy_path,
    task_name: str,
    episodes: int,
    seed: int = EVALUATION_SEED,
    task_config=None,
    deterministic: bool = True,
) -> dict:
    """The saved SAC policy at `policy_path` on `episodes` own-start episodes of `task_name` (no learning),
    episode i reset with seed ``seed * 100_003 + i``; `deterministic`: its mean action, else sampled as in
    training. A goal-conditioned policy (Dict observations, the hindsight variants) runs on the goal view.
    Returns the success rate, each episode's score and steps, and the settings."""
    sac = require_sb3().SAC
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes: expected a positive integer, got {episodes!r}")
    path = pathlib.Path(policy_path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no saved policy there (expected SB3's zip, {POLICY_FILE})")
    from stable_baselines3.common.save_util import load_from_zip_file

    from diagrams.signatures import read_verified

    # Read once and verified before SB3 sees a byte of it; SB3 then reads these bytes, not the path.
    checked = read_verified(path, "an SB3 policy zip", POLICY_BYTES)
    try:
        with earlier_module_names():
            data, _, _ = load_from_zip_file(io.BytesIO(checked), device="cpu")
        observation_space, action_space = data["observation_space"], data["action_space"]
    except Exception as error:  # noqa: BLE001 - any unreadable file gets the same message
        raise ValueError(f"{path}: not a saved SB3 SAC policy ({type(error).__name__}: {error})") from None
    goal_conditioned = isinstance(observation_space, gym.spaces.Dict)
    env = make_env(task_name, seed, task_config, goal_conditioned=goal_conditioned)
    try:
        if observation_space != env.observation_space or action_space != env.action_space:
            raise ValueError(
                f"{path}: the policy's spaces (observation {observation_space}, action {action_space}) are not "
                f"task {task_name!r}'s ({env.observation_space}, {env.action_space})"
            )
        # With the env (a hindsight buffer needs it) and a one-transition buffer: nothing is learnt here.
        with earlier_module_names():
            model = sac.load(io.BytesIO(checked), env=env, device="cpu", custom_objects={"buffer_size": 1})
        spec = env.unwrapped.task_spec
        # The policy inside the task's diagram (the env only gave SB3 its spaces): the env's episodes.
        from diagrams.deployment import deployed_policy_scores

        scores, steps = deployed_policy_scores(model.predict, env, episodes, seed, deterministic)
    finally:
        env.close()
    return {
        "task": task_name,
        "policy": str(path),
        "episodes": episodes,
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "success_rate": float(np.mean([episode_success(spec, score) for score in scores])),
        "scores": scores,
        "steps": steps,
    }


def save_progress(path, run_key: dict, model, recorder, env) -> None:
    """Write the run's whole state to `path` atomically (module docstring); called between two env steps.
    Two nested containers of tensors, numbers, strings and bytes only (torch's weights_only format): the
    state, and around it the state's bytes with their signature (`diagrams.signatures`), because SB3's model
    and replay buffer inside the state are pickles."""
    import torch

    from diagrams.files import write_bytes_atomic
    from diagrams.signatures import sign_bytes

    model_bytes, buffer_bytes = io.BytesIO(), io.BytesIO()
    model.save(model_bytes)
    model.save_replay_buffer(buffer_bytes)
    numpy_state = np.random.get_state(legacy=False)
    numpy_state["state"]["key"] = numpy_state["state"]["key"].tolist()
    state = {
        "format": PROGRESS_FORMAT,
        "run": run_key,
        "model": model_bytes.getvalue(),
        "replay_buffer": buffer_bytes.getvalue(),
        "random": {
            "torch": torch.get_rng_state(),
            "numpy": numpy_state,
            "python": random.getstate(),
            "action_space": model.action_space.np_random.bit_generator.state,
        },
        "records": [record.as_dict() for record in recorder.records],
        "aid_steps": int(recorder.aid_steps),
        "reset_counters": [
            [int(value) for value in count] if isinstance(count, list) else int(count)
            for count in env.before_last_reset
        ],
    }
    signed = io.BytesIO()
    torch.save(state, signed)
    payload = io.BytesIO()
    torch.save(
        {"format": PROGRESS_FORMAT, "state": signed.getvalue(), "signature": sign_bytes(signed.getvalue())}, payload
    )
    write_bytes_atomic(path, payload.getvalue())


def load_progress(path, run_key: dict) -> dict | None:
    """The state saved at `path` for the run `run_key`, or None when there is none yet; ValueError naming the
    file and the field when it is not such a state or belongs to another run, `UntrustedFile` when it is not
    signed with this user's key. Nothing in the file runs: both containers are read with torch's weights_only
    loader, the inner one and SB3's pickles in it only once its signature is checked."""
    import pickle

    import torch

    from diagrams.signatures import verify_bytes
    from dvrk_drake.validation import read_bounded

    path = pathlib.Path(path)
    if not path.exists():
        return None
    data = read_bounded(path, "saved learner run", PROGRESS_BYTES)
    try:
        outer = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        if not isinstance(outer, dict) or outer.get("format") != PROGRESS_FORMAT:
            found = outer.get("format") if isinstance(outer, dict) else type(outer).__name__
            raise ValueError(f"field 'format': expected {PROGRESS_FORMAT}, got {found!r}")
        if not isinstance(outer.get("state"), bytes):
            raise ValueError(f"field 'state': expected bytes, got {type(outer.get('state')).__name__}")
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as error:
        first = (str(error).strip().splitlines() or [""])[0][:300]
        raise ValueError(
            f"{path}: not a saved learner run of this version ({type(error).__name__}: {first}); delete the file to "
            "start this run afresh"
        ) from None
    verify_bytes(outer["state"], outer.get("signature"), str(path), "a saved learner run (SB3 pickles inside)")
    state = torch.load(io.BytesIO(outer["state"]), map_location="cpu", weights_only=True)
    saved_run = state.get("run", {})
    for field, expected in run_key.items():
        if saved_run.get(field) != expected:
            raise ValueError(
                f"{path}: saved by another run: field 'run.{field}' is {saved_run.get(field)!r}, this run's is "
                f"{expected!r}; delete the file to start this run afresh"
            )
    return state


def restore_progress(state: dict, env, recorder):
    """SB3's SAC on `env` as `state` left it, with `recorder` and the env's counters restored; the model's
    next reset repeats the one that began the episode the state stopped before."""
    import torch
    from stable_baselines3 import SAC

    with earlier_module_names():
        model = SAC.load(io.BytesIO(state["model"]), env=env, device="cpu")
        model.load_replay_buffer(io.BytesIO(state["replay_buffer"]))
    model._last_obs = None  # makes learn() reset the env, through the restored counters
    env.restore(state["reset_counters"])
    recorder.records = [EpisodeRecord(**record) for record in state["records"]]
    recorder.aid_steps = int(state["aid_steps"])
    rng = state["random"]
    torch.set_rng_state(rng["torch"])
    numpy_state = dict(rng["numpy"], state=dict(rng["numpy"]["state"]))
    numpy_state["state"]["key"] = np.asarray(numpy_state["state"]["key"], dtype=np.uint32)
    np.random.set_state(numpy_state)
    random.setstate(rng["python"])
    model.action_space.np_random.bit_generator.state = rng["action_space"]
    return model
