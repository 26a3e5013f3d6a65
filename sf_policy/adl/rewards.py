"""The activities' own rewards r_ADL (the paper's per-activity reward, Algorithm 1 stage 1), in Z.

Each family is a function of one trial: its Z frames F (T, d) (one row per robot step, relative to the
trial's end point), the newest frame after a step s' and the step's action a. None of them is the
surgical reward, and none uses a surgical goal: what the surgical task rewards is learnt online only
(`sf_policy.agents`). See docs/contracts.md "ADL rewards" for why these three.

* ``contact``: −‖s' − c‖, closeness to the activity's contact point c = the trial's frame of lowest speed
  away from its start and end (a spoon touching the food, a fork entering it, a cup at the bottom of its
  scoop; the tool pauses there). Only the interior `CONTACT_MARGIN` of the trial is searched, because
  every trial is at rest at both ends.
* ``path``: −min_j ‖s' − F_j‖, staying on the demonstrated path.
* ``speed``: −| ‖a‖ − ‖F_{t+1} − F_t‖ |, following the demonstrated speed profile at this phase.

On a grasp task (TaskSpec.grasp) the frames are relative to the current sub-goal, the position at the
trial's next grasp or release event (`representation`): those events are the activity's contacts, so
``contact`` is −‖s'‖ there (closeness to what the hand goes for next), and ``path`` and ``speed`` are as
above on these frames (the demonstrated speed from the hand's own displacement, not the frames' jump when
the sub-goal changes). Two more families use the trial's grasp channel (Trial.grip, Trial.held):

* ``grip``: −|g' − G_{t+1}|, following the demonstrated grip at this phase;
* ``held``: 1 while the demonstration holds the object after the step and the step's grip is closed on it
  (g' <= GRIP_CLOSED), else 0: holding what the activity holds, only with a closed hand.

On an obstacle task (TaskSpec.obstacle) one more family uses the trial's object (Trial.obstacle), the
segment from its base centre to its top centre:

* ``clearance``: −max(0, d_min − dist(s', segment)), where d_min is the smallest distance the demonstration
  itself kept from the segment: coming closer to the object than the person did is penalised by how much.
  It has no free parameter; a motion that passes through the object (d_min 0) teaches nothing with it.

``goal-distance`` (−‖s'‖, the distance to the trial's end point) is the reward that equals the surgical
reward after `SFGPIConfig.reward_scale`; it exists only for the labelled `known-reward` variant.
"""

from __future__ import annotations

import numpy as np

ACTIVITY_REWARDS = ("contact", "path", "speed")
GRASP_REWARDS = ("grip", "held")
OBSTACLE_REWARDS = ("clearance",)
KNOWN_REWARD = ("goal-distance",)
REWARD_FAMILIES = ACTIVITY_REWARDS + GRASP_REWARDS + OBSTACLE_REWARDS + KNOWN_REWARD
# A grip at most this fraction of its widest counts as closed on the object (own choice; the robot jaw's
# "closed on the gauze", 0.1 rad of a 0.8 rad opening, is 0.13 of its aperture).
GRIP_CLOSED = 0.15
CONTACT_MARGIN = 0.1  # fraction of the trial excluded at each end when looking for the contact instant


def task_families(families, grasp: bool, obstacle: bool = False) -> tuple:
    """The families a task pretrains on: the activity families gain the grasp families on a grasp task and
    the obstacle family on an obstacle task."""
    families = check_families(families)
    if families == ACTIVITY_REWARDS:
        return families + (GRASP_REWARDS if grasp else ()) + (OBSTACLE_REWARDS if obstacle else ())
    return families


def check_families(families) -> tuple:
    families = tuple(str(f) for f in families)
    unknown = [f for f in families if f not in REWARD_FAMILIES]
    if not families or unknown or len(set(families)) != len(families):
        raise ValueError(f"reward families: expected distinct names from {REWARD_FAMILIES}, got {families}")
    return families


def contact_index(frames: np.ndarray) -> int:
    """Index of the trial's contact frame: the lowest-speed frame of the interior (see the module docstring)."""
    count = len(frames)
    speed = np.zeros(count)
    if count >= 2:
        step = np.linalg.norm(np.diff(frames, axis=0), axis=1)
        speed[1:-1] = 0.5 * (step[:-1] + step[1:])
        speed[0], speed[-1] = step[0], step[-1]
    first = int(np.floor(CONTACT_MARGIN * count))
    last = max(first + 1, int(np.ceil((1.0 - CONTACT_MARGIN) * count)))
    return first + int(np.argmin(speed[first:last]))


def _distance_to_path(points: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(N,) distance of each point (N, d) to the nearest frame (T, d), in chunks to bound memory."""
    out = np.empty(len(points))
    for start in range(0, len(points), 512):
        chunk = points[start : start + 512]
        out[start : start + 512] = np.sqrt(((chunk[:, None, :] - frames[None]) ** 2).sum(-1).min(axis=1))
    return out


def segment_distance(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(N,) distance of each point (N, d) to the segment from `start` to `end` (d,)."""
    axis = end - start
    along = np.clip(((points - start) @ axis) / max(float(axis @ axis), 1e-300), 0.0, 1.0)
    return np.linalg.norm(points - (start + along[:, None] * axis), axis=1)


def trial_rewards(
    frames: np.ndarray,
    newest: np.ndarray,
    actions: np.ndarray,
    families,
    grasp=None,
    demonstrated_steps=None,
    obstacle=None,
) -> np.ndarray:
    """(N, len(families)) rewards of N steps of one trial: `newest` (N, d) the newest frame after each step,
    `actions` (N, d) the steps, row i belonging to the trial's step i (so that its demonstrated speed is
    ‖F_{i+1} − F_i‖). `demonstrated_steps` (T − 1, d): the hand's own displacements where they are not the
    frames' differences (on a grasp trial the frames jump with the sub-goal at each grasp or release).
    `grasp` (the grasp families): {'grip': the steps' grip g' (N,), 'demonstrated_grip': G_{t+1} (N,),
    'demonstrated_held': the held flag after each step (N,)}. `obstacle` (the obstacle family): the object's
    (base, top) in the frames' coordinates, (2, d)."""
    frames = np.asarray(frames, dtype=float)
    if grasp is None and any(f in GRASP_REWARDS for f in families):
        raise ValueError(f"reward families {GRASP_REWARDS}: need the trial's grasp channel (a grasp task)")
    if obstacle is None and any(f in OBSTACLE_REWARDS for f in families):
        raise ValueError(f"reward families {OBSTACLE_REWARDS}: need the trial's obstacle channel (an obstacle task)")
    columns = []
    if demonstrated_steps is None:
        demonstrated_steps = np.diff(frames, axis=0)
    demonstrated_speed = np.linalg.norm(np.asarray(demonstrated_steps, dtype=float), axis=1)
    for family in families:
        if family == "contact":
            contact = np.zeros(frames.shape[1]) if grasp is not None else frames[contact_index(frames)]
            columns.append(-np.linalg.norm(newest - contact, axis=1))
        elif family == "path":
            columns.append(-_distance_to_path(newest, frames))
        elif family == "speed":
            columns.append(-np.abs(np.linalg.norm(actions, axis=1) - demonstrated_speed[: len(actions)]))
        elif family == "grip":
            columns.append(-np.abs(grasp["grip"] - grasp["demonstrated_grip"]))
        elif family == "held":
            columns.append(grasp["demonstrated_held"] * (grasp["grip"] <= GRIP_CLOSED))
        elif family == "clearance":
            base, top = np.asarray(obstacle, dtype=float)
            kept = float(segment_distance(frames, base, top).min())
            columns.append(-np.maximum(0.0, kept - segment_distance(newest, base, top)))
        elif family == "goal-distance":
            columns.append(-np.linalg.norm(newest, axis=1))
        else:
            raise ValueError(f"reward family: expected one of {REWARD_FAMILIES}, got {family!r}")
    return np.stack(columns, axis=1)
