"""Jump starts (JSRL, Uchendu et al. 2022): a guide's path rolls the learner in, on a shrinking curriculum.

`JumpStart(env, guide, seed)` wraps a registered, normalised PSM env (``gym.make("dvrk/...")``) the way
`diagrams.learners.grasped_starts.GraspedStarts` does: every second episode is an *aided* one. After its reset
the guide, a `sf_policy.replay.PathFollower` (retargeted human trials, their matched non-human motion, or the
scripted reference), steps the env along the first part of its own path, and the learner takes over from
there. These steps happen inside ``reset``, so the learner never sees or stores them; each step's ``info``
says whether its episode is aided (``info['aided']``) and how many guide steps its reset took
(``info['aid_steps']``), so a caller keeps the aided episodes out of its results and still counts their env
steps. The other episodes start from the task's own start, unaided: they are the learner alone.

The curriculum (fixed before any run, not tuned): stage k rolls the guide in until it has passed
``JUMP_START_FRACTIONS[k]`` of its path's waypoints; once the learner has succeeded in at least
``ADVANCE_SUCCESS`` of the last ``ADVANCE_WINDOW`` aided episodes of a stage, the next, shorter stage begins;
after the last stage no episode is aided. A roll-in that ends its episode (the guide reached the goal, or
the time limit) is replaced by a plain reset, as an unaided episode.

Each aided episode's guide is reset with its own seed, ``seed * stride + resets`` apart from every training
seed, so a run is deterministic and resumes from `resume_state` / `restore_state`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

# The fraction of the guide's path each stage rolls in: JSRL's curriculum from most of the guide's horizon down.
JUMP_START_FRACTIONS = (0.8, 0.6, 0.4, 0.2)
ADVANCE_WINDOW = 10
ADVANCE_SUCCESS = 0.5
# Guide seeds: JUMP_START_SEED_OFFSET + seed * stride + reset index, apart from training and prior seeds.
JUMP_START_SEED_OFFSET = 97_000
GUIDE_KINDS = ("replay", "scripted")


class JumpStart(gym.Wrapper):
    """Every second episode rolled in by `guide` over the curriculum's fraction of its path (module docstring)."""

    def __init__(self, env: gym.Env, guide, seed: int):
        super().__init__(env)
        base = env.unwrapped
        if not base.normalize:
            raise ValueError("JumpStart: expected the normalised env (normalize=True)")
        if not hasattr(guide, "path") or not hasattr(guide, "index"):
            raise ValueError(f"JumpStart: the guide must follow a path (a PathFollower), got {type(guide).__name__}")
        from diagrams.learners.runner import EPISODE_SEED_STRIDE

        self.guide = guide
        self.guide_seed_base = JUMP_START_SEED_OFFSET + int(seed) * EPISODE_SEED_STRIDE
        self.resets, self.stage, self.window = 0, 0, []
        self.aided, self.aid_steps, self.succeeded = False, 0, False

    @property
    def fraction(self) -> float:
        """The stage's roll-in fraction of the guide's path; 0 once the curriculum is over."""
        return JUMP_START_FRACTIONS[self.stage] if self.stage < len(JUMP_START_FRACTIONS) else 0.0

    def reset(self, *, seed=None, options=None):
        if self.aided:
            self._score_aided_episode(self.succeeded)
        self.aided = self.resets % 2 == 1 and self.fraction > 0.0
        guide_seed = self.guide_seed_base + self.resets
        self.resets += 1
        self.aid_steps, self.succeeded = 0, False
        observation, info = self.env.reset(seed=seed, options=options)
        if self.aided:
            observation, info = self._roll_in(observation, info, guide_seed, seed, options)
        return observation, self._tagged(info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.succeeded = self.succeeded or bool(info.get("success", False))
        return observation, reward, terminated, truncated, self._tagged(info)

    def _roll_in(self, observation, info, guide_seed, seed, options):
        base = self.env.unwrapped
        self.guide.reset(seed=guide_seed)
        while True:
            physical = self.guide.act(np.asarray(info["observation_physical"], dtype=float))
            if self.guide.index >= self.fraction * len(self.guide.path):
                return observation, info  # the learner takes over before the guide's next step
            observation, _, terminated, truncated, info = self.env.step(base.normalization.unit_action(physical))
            self.aid_steps += 1
            if terminated or truncated:
                self.aided = False
                return self.env.reset(seed=seed, options=options)

    def _score_aided_episode(self, success: bool) -> None:
        self.window.append(bool(success))
        self.window = self.window[-ADVANCE_WINDOW:]
        if len(self.window) == ADVANCE_WINDOW and np.mean(self.window) >= ADVANCE_SUCCESS:
            self.stage, self.window = self.stage + 1, []

    def _tagged(self, info) -> dict:
        return {**info, "aided": self.aided, "aid_steps": self.aid_steps, "jump_start_stage": self.stage}

    def resume_state(self) -> list:
        """What a resumed run needs to go on as this one would: resets, stage, the stage's window, the last
        episode's aid and success."""
        return [self.resets, self.stage, int(self.aided), int(self.succeeded), *map(int, self.window)]

    def restore_state(self, state) -> None:
        if len(state) < 4 or len(state) > 4 + ADVANCE_WINDOW:
            raise ValueError(f"jump-start state: expected 4 to {4 + ADVANCE_WINDOW} integers, got {len(state)}")
        self.resets, self.stage = int(state[0]), int(state[1])
        self.aided, self.succeeded = bool(state[2]), bool(state[3])
        self.window = [bool(value) for value in state[4:]]


def make_guide(kind: str, task, task_spec, seed: int, data=None, run_adl=None, run_skills=None):
    """The guide of a jump-start arm on `task` (its entry) under `task_spec`: 'replay' (retargeted trials of
    `data`) or 'scripted' (no data)."""
    from diagrams.learners.adl_replay import replay_agent, scripted_agent

    if kind == "replay":
        if data is None:
            raise ValueError("jump-start guide 'replay': expected its data (a ReplayData), got None")
        return replay_agent(task, task_spec, seed, data, run_adl, run_skills)[0]
    if kind == "scripted":
        return scripted_agent(task, task_spec, seed)
    raise ValueError(f"jump-start guide: expected one of {GUIDE_KINDS}, got {kind!r}")
