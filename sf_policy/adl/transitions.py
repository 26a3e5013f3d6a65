"""(s, a, r, s', a', done) transitions in Z from human trials, ready for successor-feature training.

For a trial in Z (see `representation`; frames relative to the trial's end point): s_t = the last
`history` frames, oldest first (the first frames padded by repeating the first), a_t = F_{t+1} − F_t,
r_t = the activity's own rewards of that step (`rewards`: one column per reward family), next_action
a_{t+1} the demonstrated next action (zero on the last transition, where done = 1 so the TD target does
not use it).

Counterfactual actions: demonstrations cover only the actions a human took, so a value learned on them
alone is unreliable for other actions, and GPI's argmax over sampled candidates finds exactly those
errors (with a frame history the demonstrations also tie the action to the past velocity, and the
values learned momentum instead of the goal). Because a Z action is by construction the displacement of
the tracked point, s' is known for any action: the newest frame moves by a. Each demonstrated transition
is therefore also replayed with actions drawn uniformly within the robot's bound in Z, with the same
activity rewards evaluated at the displaced point and the demonstrated next action (the human carries on
with the plan). Neither the surgical reward nor the surgical goal is used.

Grasp tasks (`Representation.grasp`): a frame is (position − sub-goal, grip, held) and the sub-goal moves on
at each grasp or release event, so a step's position action is the displacement of the point (the change
of the end-relative position), its grip action the grip of the next sample; a replayed step moves the
point by a, sets the grip to the action's and keeps the demonstrated held flag and sub-goal (the human
carries on with the plan; the `held` reward only pays if the replayed grip is closed).

Obstacle tasks (`Representation.obstacle`): a frame is (p − end, p − top, p − base) of the trial's object, all
three parts displaced by one action (the point's); the activity rewards are those of the end-relative part,
as on the paper's tasks, and `clearance` is measured from the object's base and top in that part's frame.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, fields

import numpy as np

from ..task_spec import TaskSpec
from ..validation import finite_array, read_data_file
from .augment import AugmentConfig, augment
from .representation import Representation
from .rewards import ACTIVITY_REWARDS, GRASP_REWARDS, OBSTACLE_REWARDS, check_families, trial_rewards


@dataclass
class Transitions:
    """Arrays in Z, float32: state (N, ds), action (N, da), reward (N, R) (one column per reward family;
    a 1-D reward is one family), next_state (N, ds), next_action (N, da), done (N,) with 1.0 on a trial's
    last transition."""

    state: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_state: np.ndarray
    next_action: np.ndarray
    done: np.ndarray

    def __post_init__(self):
        for f in fields(self):  # real, finite numbers only: a NaN reward would poison every TD target
            setattr(self, f.name, finite_array(f"Transitions.{f.name}", getattr(self, f.name)).astype(np.float32))
        if self.reward.ndim == 1:
            self.reward = self.reward[:, None]
        dims = {"state": 2, "action": 2, "reward": 2, "next_state": 2, "next_action": 2, "done": 1}
        for name, ndim in dims.items():
            if getattr(self, name).ndim != ndim:
                raise ValueError(f"Transitions.{name}: expected {ndim}-D rows, got shape {getattr(self, name).shape}")
        n = self.state.shape[0]
        for f in fields(self):
            if getattr(self, f.name).shape[0] != n:
                raise ValueError(
                    f"Transitions.{f.name}: expected {n} rows like state, got {getattr(self, f.name).shape[0]}"
                )
        for name, like in (("next_state", "state"), ("next_action", "action")):
            if getattr(self, name).shape[1] != getattr(self, like).shape[1]:
                raise ValueError(
                    f"Transitions.{name}: expected width {getattr(self, like).shape[1]} like {like}, got "
                    f"{getattr(self, name).shape[1]}"
                )
        if not np.isin(self.done, (0.0, 1.0)).all():
            row = int(np.argmax(~np.isin(self.done, (0.0, 1.0))))
            raise ValueError(f"Transitions.done: expected 0 or 1, row {row} is {self.done[row]}")

    @classmethod
    def load(cls, path, state_dim: int | None = None, action_dim: int | None = None) -> "Transitions":
        """The transitions in the .npz at `path` (as `np.savez` writes the fields), read without pickles and
        bounded; a truncated file, a missing field, bad values or (given) another task's widths are refused
        with a ValueError naming the file."""
        import io
        import zipfile

        data = read_data_file(path, "transitions")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as archive:
                missing = [f.name for f in fields(cls) if f.name not in archive.files]
                if missing:
                    raise ValueError(f"missing field(s) {missing}; has {sorted(archive.files)}")
                arrays = {f.name: archive[f.name] for f in fields(cls)}
            transitions = cls(**arrays)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as error:
            raise ValueError(f"transitions {path}: {error}") from None
        for name, width, expected in (("state", state_dim, "state_dim"), ("action", action_dim, "action_dim")):
            if width is not None and getattr(transitions, name).shape[1] != width:
                raise ValueError(
                    f"transitions {path}: field {name!r} has width {getattr(transitions, name).shape[1]}, the "
                    f"task's {expected} is {width}"
                )
        return transitions

    def __len__(self) -> int:
        return int(self.state.shape[0])

    @classmethod
    def empty(cls, state_dim: int, action_dim: int, families: int = 1) -> "Transitions":
        return cls(
            np.zeros((0, state_dim)),
            np.zeros((0, action_dim)),
            np.zeros((0, families)),
            np.zeros((0, state_dim)),
            np.zeros((0, action_dim)),
            np.zeros(0),
        )

    @classmethod
    def concatenate(cls, parts) -> "Transitions":
        parts = list(parts)
        if not parts:
            raise ValueError("Transitions.concatenate: expected at least one Transitions")
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    def __add__(self, other: "Transitions") -> "Transitions":
        return Transitions.concatenate([self, other])


def _stack_history(frames: np.ndarray, history: int) -> np.ndarray:
    """(T, d) → (T, history·d): row t holds frames t−history+1 … t, the missing first ones repeat frame 0."""
    padded = np.concatenate([np.repeat(frames[:1], history - 1, axis=0), frames])
    return np.concatenate([padded[k : k + len(frames)] for k in range(history)], axis=1)


def trial_transitions(frames: np.ndarray, history: int, families=ACTIVITY_REWARDS) -> Transitions | None:
    """Demonstrated transitions of one trial given its Z frames (T, d); None if T < 2 (no transition)."""
    if len(frames) < 2:
        return None
    states = _stack_history(frames, history)
    actions = np.diff(frames, axis=0)
    count = len(actions)
    next_action = np.concatenate([actions[1:], np.zeros((1, actions.shape[1]))])
    done = np.zeros(count)
    done[-1] = 1.0
    return Transitions(
        state=states[:-1],
        action=actions,
        reward=trial_rewards(frames, frames[1:], actions, families),
        next_state=states[1:],
        next_action=next_action,
        done=done,
    )


def object_in_goal_frame(frames: np.ndarray) -> np.ndarray:
    """(2, 3): the object's base and top centre in the end-relative part of obstacle-task frames (T, 9)."""
    return np.stack([frames[0, :3] - frames[0, 6:9], frames[0, :3] - frames[0, 3:6]])


def obstacle_trial_transitions(frames: np.ndarray, families=ACTIVITY_REWARDS) -> Transitions | None:
    """Demonstrated transitions of one trial on an obstacle task (frames (T, 9): `human_frames`)."""
    if len(frames) < 2:
        return None
    actions = np.diff(frames[:, :3], axis=0)
    done = np.zeros(len(actions))
    done[-1] = 1.0
    obstacle = object_in_goal_frame(frames)
    return Transitions(
        state=frames[:-1],
        action=actions,
        reward=trial_rewards(frames[:, :3], frames[1:, :3], actions, families, obstacle=obstacle),
        next_state=frames[1:],
        next_action=np.concatenate([actions[1:], np.zeros((1, 3))]),
        done=done,
    )


def obstacle_counterfactual_transitions(frames, demonstrated: Transitions, representation, rng, families):
    """One obstacle-task trial's transitions replayed with random actions (module docstring)."""
    actions = representation.sample_z_actions(rng, len(demonstrated)).astype(np.float32)
    next_state = demonstrated.state + np.tile(actions, 3)
    return Transitions(
        state=demonstrated.state,
        action=actions,
        reward=trial_rewards(
            frames[:, :3], next_state[:, :3], actions, families, obstacle=object_in_goal_frame(frames)
        ),
        next_state=next_state,
        next_action=demonstrated.next_action,
        done=demonstrated.done,
    )


def hand_steps(frames: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """(T - 1, 3) the hand's own displacements of a grasp trial: its frames are sub-goal-relative, so the
    steps are taken end-relative (frame + offset), free of the sub-goal's jump at a grasp or release."""
    return np.diff(frames[:, :3] + offsets, axis=0)


def grasp_trial_transitions(frames: np.ndarray, offsets: np.ndarray, families) -> Transitions | None:
    """Demonstrated transitions of one grasp trial (frames (T, 5), offsets (T, 3): `human_grasp_frames`)."""
    if len(frames) < 2:
        return None
    steps = hand_steps(frames, offsets)
    actions = np.concatenate([steps, frames[1:, 3:4]], axis=1)
    count = len(actions)
    done = np.zeros(count)
    done[-1] = 1.0
    grasp = {"grip": frames[1:, 3], "demonstrated_grip": frames[1:, 3], "demonstrated_held": frames[1:, 4]}
    return Transitions(
        state=frames[:-1],
        action=actions,
        reward=trial_rewards(frames[:, :3], frames[1:, :3], steps, families, grasp, demonstrated_steps=steps),
        next_state=frames[1:],
        next_action=np.concatenate([actions[1:], np.zeros((1, actions.shape[1]))]),
        done=done,
    )


def grasp_counterfactual_transitions(
    frames: np.ndarray, offsets: np.ndarray, demonstrated: Transitions, representation, rng, families
) -> Transitions:
    """One grasp trial's transitions replayed with random actions (module docstring)."""
    actions = representation.sample_z_actions(rng, len(demonstrated)).astype(np.float32)
    moved = frames[:-1, :3] + offsets[:-1] + actions[:, :3]  # the point after the step, end-relative
    next_state = np.concatenate([moved - offsets[1:], actions[:, 3:4], frames[1:, 4:5]], axis=1)
    grasp = {"grip": actions[:, 3], "demonstrated_grip": frames[1:, 3], "demonstrated_held": frames[1:, 4]}
    return Transitions(
        state=demonstrated.state,
        action=actions,
        reward=trial_rewards(
            frames[:, :3], next_state[:, :3], actions[:, :3], families, grasp, hand_steps(frames, offsets)
        ),
        next_state=next_state,
        next_action=demonstrated.next_action,
        done=demonstrated.done,
    )


def counterfactual_transitions(
    frames: np.ndarray,
    demonstrated: Transitions,
    representation: Representation,
    rng: np.random.Generator,
    families=ACTIVITY_REWARDS,
) -> Transitions:
    """One trial's `demonstrated` transitions replayed with random actions within the robot's bound in Z, the
    activity rewards evaluated at the displaced point (see the module docstring)."""
    frame_dim = frames.shape[1]
    actions = representation.sample_z_actions(rng, len(demonstrated)).astype(np.float32)
    newest = demonstrated.state[:, -frame_dim:] + actions
    next_state = np.concatenate([demonstrated.state[:, frame_dim:], newest], axis=1)
    return Transitions(
        state=demonstrated.state,
        action=actions,
        reward=trial_rewards(frames, newest, actions, families),
        next_state=next_state,
        next_action=demonstrated.next_action,
        done=demonstrated.done,
    )


def make_transitions(
    trials,
    task_spec: TaskSpec,
    representation: Representation,
    rng: np.random.Generator,
    augment_copies: int = 0,
    augment_config: AugmentConfig = AugmentConfig(),
    counterfactual_copies: int = 1,
    reward_families=ACTIVITY_REWARDS,
) -> Transitions:
    """Transitions in Z of `trials` plus `augment_copies` randomly rotated/translated copies of each, plus
    `counterfactual_copies` replays of every transition with random actions (module docstring); one reward
    column per name in `reward_families` (`sf_policy.adl.rewards`).

    `representation` must be fitted (for the same task). PSM copies are 3-D rotations (Appendix C.1); an ECM
    principal-plane projection does not change under a 3-D rotation, so ECM copies are rotated within the
    image plane instead. Trials that give no transition after resampling are skipped with one warning that
    counts them."""
    if representation.task_spec is None:
        raise ValueError("representation: not fitted; call Representation().fit(trials, task_spec) first")
    if (
        representation.task_spec.name != task_spec.name
        or representation.task_spec.observation_dim != task_spec.observation_dim
    ):
        raise ValueError(f"representation: fitted for task {representation.task_spec.name!r}, not {task_spec.name!r}")
    trials = list(trials)
    copies = int(augment_copies)
    if task_spec.embodiment == "psm":
        jobs = [(t, 0.0) for t in augment(trials, rng, copies, augment_config)]
    else:
        originals = [(t, 0.0) for t in trials] if augment_config.include_original else []
        angles = rng.uniform(-np.pi, np.pi, size=(copies, len(trials)))
        jobs = originals + [(t, angles[c, i]) for c in range(copies) for i, t in enumerate(trials)]
    families = check_families(reward_families)
    if any(f in GRASP_REWARDS for f in families) and not task_spec.grasp:
        raise ValueError(f"reward families {GRASP_REWARDS}: task {task_spec.name!r} has no grasp channel")
    if any(f in OBSTACLE_REWARDS for f in families) and not task_spec.obstacle:
        raise ValueError(f"reward families {OBSTACLE_REWARDS}: task {task_spec.name!r} has no obstacle channel")
    if counterfactual_copies < 0:
        raise ValueError(f"counterfactual_copies: expected a count >= 0, got {counterfactual_copies}")
    demonstrated_parts, skipped = [], 0
    replay_parts = [[] for _ in range(int(counterfactual_copies))]  # copy c of every trial, in trial order
    for trial, angle in jobs:
        if task_spec.grasp:
            frames, offsets = representation.human_grasp_frames(trial)
            part = grasp_trial_transitions(frames, offsets, families)
        elif task_spec.obstacle:
            frames = representation.human_frames(trial)
            part = obstacle_trial_transitions(frames, families)
        else:
            frames = representation.human_frames(trial, angle)
            part = trial_transitions(frames, task_spec.history, families)
        if part is None:
            skipped += 1
            continue
        demonstrated_parts.append(part)
        for copy in replay_parts:
            if task_spec.grasp:
                copy.append(grasp_counterfactual_transitions(frames, offsets, part, representation, rng, families))
            elif task_spec.obstacle:
                copy.append(obstacle_counterfactual_transitions(frames, part, representation, rng, families))
            else:
                copy.append(counterfactual_transitions(frames, part, representation, rng, families))
    if skipped:
        warnings.warn(
            f"make_transitions: skipped {skipped} of {len(jobs)} trials shorter than one transition "
            f"at the resampling period {representation.human_period_s:.4g} s",
            stacklevel=2,
        )
    if not demonstrated_parts:
        return Transitions.empty(representation.state_dim, representation.action_dim, len(families))
    return Transitions.concatenate(demonstrated_parts + [part for copy in replay_parts for part in copy])
