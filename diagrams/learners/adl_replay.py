"""Human motion executed on the robot: the data arms of `adl-replay` and of the prior-buffer learners.

`ReplayData` names the trials an arm draws from: a load_adl source and activities, or the task's own set and
the run's `--adl` / `--skills` when left open, and whether the arm is the non-human motion matched to that
human set (`sf_policy.adl.nonhuman_dataset`: same timing, start and path length). `replay_trials` loads them
(once per process). `replay_agent` builds the `adl-replay` agent, `scripted_agent` the no-data reference;
`prior_episodes` executes a prior (retargeted trials, scripted, oracle or random actions) in a learner's own
env and returns its transitions for `diagrams.learners.prior_buffer.PriorMixedHerBuffer`, which gives half of every
batch from them (RLPD-style). The rules are in docs/contracts.md, "Retargeting".
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from diagrams.tasks.registry import TaskEntry

# A run that leaves the data open uses the built-in set.
DEFAULT_ADL = "builtin"
# The prior buffer's size in env transitions, the same for every prior arm (matched by construction).
PRIOR_TRANSITIONS = 5_000
# Prior episodes reset with seeds PRIOR_SEED_OFFSET + seed * stride + j: apart from every training episode
# (seed * stride + i, i < 90_000) and from the fitted probes' oracle episodes (offset 90_000).
PRIOR_SEED_OFFSET = 95_000
PRIOR_KINDS = ("replay", "scripted", "oracle", "random")
# The built-in sets are synthesised from this seed, the data every adaptation seed shares.
DATA_SEED = 0


@dataclass(frozen=True)
class ReplayData:
    """What an arm replays. `adl` None: the run's source (default builtin); `activities` None: the run's
    skills, else the task's own ADL set; `nonhuman`: the matched non-human motion of that human data;
    `end_rule`: how a retargeted segment ends on the robot's end (sf_policy.adl.retarget)."""

    adl: str | None = None
    activities: tuple | None = None
    nonhuman: bool = False
    end_rule: str = "step"

    def resolve(self, task: TaskEntry, run_adl: str | None = None, run_skills=None) -> tuple[str, tuple | None, bool]:
        """(load_adl source, activities or None for all of the source's, nonhuman) for `task`."""
        from sf_policy.adl import adl_set

        if self.adl is not None:
            return self.adl, self.activities, self.nonhuman
        adl = run_adl or DEFAULT_ADL
        if run_skills:
            return adl, tuple(run_skills), self.nonhuman
        if adl == DEFAULT_ADL:
            return adl, tuple(adl_set(task.adl_set_or())), self.nonhuman
        return adl, None, self.nonhuman

    @property
    def follows_run(self) -> bool:
        """Whether `--adl` / `--skills` choose its data."""
        return self.adl is None


@functools.lru_cache(maxsize=16)
def replay_trials(adl: str, activities: tuple | None, nonhuman: bool) -> tuple:
    """The trials of a resolved `ReplayData` (cached: every episode of a job draws from them)."""
    from sf_policy.adl import load_adl, nonhuman_dataset

    if adl == DEFAULT_ADL:
        dataset = load_adl(adl, seed=DATA_SEED, activities=list(activities) if activities else None)
    else:
        dataset = load_adl(adl, seed=DATA_SEED)
        if activities:
            dataset = dataset.subset(list(activities))
    if nonhuman:
        dataset = nonhuman_dataset(dataset, DATA_SEED)
    trials = tuple(dataset.all_trials())
    if not trials:
        raise ValueError(f"ADL data {adl!r} ({activities or 'all activities'}): no trials to replay")
    return trials


def replay_floor(task: TaskEntry, task_spec) -> float:
    """The lowest waypoint height in the follower's planning frame: the object's centre (on a reach task the
    gauze's, goal_height below the goal; on a grasp task the object's, the frame's origin)."""
    if task_spec.grasp is not None:
        return 0.0
    config = task.default_config()
    return -float(getattr(config, "goal_height", 0.0))


def replayable_trials(task_spec, trials, source: str) -> tuple:
    """The trials a task can replay: all of them on a reach task; on a grasp task those whose grasp channel
    shows a reach before the object is held and a carry while it is held (a trial that starts holding the
    object, a placing, has no reach to map). ValueError when none is left."""
    if task_spec.grasp is None:
        return tuple(trials)
    if not all(trial.has_grasp for trial in trials):
        raise ValueError(
            f"ADL data {source}: task {task_spec.name!r} grasps an object and these trials carry no grasp "
            "channel (grip, held); use a set that has one, e.g. the built-in 'pick-place'"
        )
    from sf_policy.adl.retarget import grasp_split

    usable = tuple(trial for trial in trials if grasp_split(trial.held) is not None)
    if not usable:
        raise ValueError(f"ADL data {source}: no trial reaches for the object before holding it")
    return usable


def replay_agent(task: TaskEntry, task_spec, seed: int, data: ReplayData, run_adl=None, run_skills=None):
    """The `adl-replay` agent on `task` (its entry) under `task_spec` (the spec of the env it runs in)."""
    from sf_policy.replay import PathFollower, ReplayPlanner

    adl, activities, nonhuman = data.resolve(task, run_adl, run_skills)
    source = f"{'nonhuman:' if nonhuman else ''}{adl} {activities or ''}".strip()
    trials = replayable_trials(task_spec, replay_trials(adl, activities, nonhuman), source)
    floor = replay_floor(task, task_spec)
    planner = ReplayPlanner(trials, task_spec.control_period, floor=floor, end_rule=data.end_rule)
    stats = {"replay_data": {"adl": adl, "activities": list(activities or ()), "nonhuman": nonhuman}}
    follower = PathFollower(task_spec, planner, seed=seed, wrist=task.make_wrist_rule(task_spec))
    return follower, {**stats, "replay_trials": len(trials)}


def scripted_agent(task: TaskEntry, task_spec, seed: int):
    """The scripted stay-high-then-descend reference on `task` (its entry) under `task_spec`."""
    from sf_policy.replay import PathFollower, scripted_plan, step_bound

    plan = scripted_plan(step_bound(task_spec))
    return PathFollower(task_spec, plan, seed=seed, wrist=task.make_wrist_rule(task_spec))


class RandomAgent:
    """Uniform random actions within the task's bounds (the random-action prior)."""

    def __init__(self, task_spec, seed: int):
        self.spec, self.rng = task_spec, np.random.default_rng([int(seed), 31])

    def reset(self, seed=None):
        if seed is not None:
            self.rng = np.random.default_rng([int(seed), 31])

    def act(self, observation):
        return self.rng.uniform(self.spec.low, self.spec.high)


class OracleAgent:
    """The task's scripted oracle (it reads the simulator's state: a privileged reference prior)."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed=None):
        task = self.env.unwrapped.task
        self.oracle = self.env.unwrapped.task_entry.make_oracle(task)

    def act(self, observation):
        return self.oracle.act(observation)


def prior_agent(kind: str, env, seed: int, data: ReplayData | None, run_adl=None, run_skills=None):
    task, spec = env.unwrapped.task_entry, env.unwrapped.task_spec
    if kind == "replay":
        return replay_agent(task, spec, seed, data, run_adl, run_skills)[0]
    if kind == "scripted":
        return scripted_agent(task, spec, seed)
    if kind == "oracle":
        return OracleAgent(env)
    if kind == "random":
        return RandomAgent(spec, seed)
    raise ValueError(f"prior kind: expected one of {PRIOR_KINDS}, got {kind!r}")


@dataclass
class PriorEpisodes:
    """Transitions of a prior executed in a learner's env: one list of SB3-style tuples per episode
    (observation dict, next observation dict, unit action, reward, done, info), all kept."""

    episodes: list
    successes: int
    transitions: int

    def summary(self) -> dict:
        return {
            "prior_episodes": len(self.episodes),
            "prior_successes": self.successes,
            "prior_steps": self.transitions,
        }


def prior_episodes(
    env,
    kind: str,
    seed: int,
    data: ReplayData | None = None,
    run_adl=None,
    run_skills=None,
    transitions: int = PRIOR_TRANSITIONS,
) -> PriorEpisodes:
    """Execute `kind` in `env` (the learner's own goal-conditioned, normalised env stack, so the rewards and
    observations are the ones it learns from) on episodes reset with seeds apart from its training, until
    `transitions` transitions are stored; the last episode is cut there (marked as a time limit, so it is not
    taken for an ending). The agent sees the physical observation (`info['observation_physical']`)."""
    from diagrams.envs import Normalization
    from diagrams.learners.runner import EPISODE_SEED_STRIDE

    base = env.unwrapped
    normalization = Normalization(base.task_spec)
    agent = prior_agent(kind, env, seed, data, run_adl, run_skills)
    episodes, successes, stored = [], 0, 0
    episode_seed = PRIOR_SEED_OFFSET + int(seed) * EPISODE_SEED_STRIDE
    while stored < transitions:
        observation, info = env.reset(seed=episode_seed)
        agent.reset(seed=episode_seed)
        episode_seed += 1
        physical, rows, success = info["observation_physical"], [], False
        while True:
            unit = normalization.unit_action(agent.act(np.asarray(physical, dtype=float)))
            next_observation, reward, terminated, truncated, info = env.step(unit)
            success = success or bool(info.get("success", False))
            stored += 1
            cut = stored >= transitions and not (terminated or truncated)
            step_info = {**info, "TimeLimit.truncated": bool((truncated or cut) and not terminated)}
            rows.append(
                (observation, next_observation, unit, float(reward), bool(terminated or truncated or cut), step_info)
            )
            observation, physical = next_observation, info["observation_physical"]
            if terminated or truncated or cut:
                break
        episodes.append(rows)
        successes += int(success)
    return PriorEpisodes(episodes, successes, stored)
