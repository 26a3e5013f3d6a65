"""The built-in activity set: a SYNTHETIC STAND-IN for the DIM daily-activity recordings.

No recorded human data is shipped. Each activity below is a hand-written script of human motor-control
primitives (`motor_models`: minimum-jerk reaches, two-thirds power law curves, ballistic strikes), plus
physiological tremor and trial-to-trial variability of amplitude, duration, start point and heading. The
names follow the activities the paper mentions (spoon-pick, fork-spear, measuring-cup scoop/pour, ...);
the shapes are plausible guesses, not measurements. It is the default when no dataset path is given, so
that everything downstream runs without the (unverified) DIM files. Same seed, same trajectories.

Frame: x forward (away from the person), y left, z up; metres; 60 Hz (a Polhemus-like rate, unverified).

Grasp channel (Trial.grip, Trial.held): only the activities that pick up or put down an object carry one
(GRASP_ACTIVITIES: tongs close on the food after a reach-to-grasp and open to drop it; a carried object is
set down and let go); in every other activity the tool is held throughout and the trial has no channel.

Obstacle channel (Trial.obstacle): the activities of OBSTACLE_ACTIVITIES reach over an everyday object to a
point beyond and below its top (into a box, behind a mug, into a pot) on the minimum-jerk via-point path of
Flash & Hogan (1985), the via point `OBSTACLE_CLEARANCE_M` above the object's top, and carry the object's
base and top centre. They are not in BUILTIN_ACTIVITIES (the set 'builtin' loads and the ablations draw
from), so adding them changed no other trial.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .motor_models import StrokeBuilder, tremor
from .trial import Dataset, Trial


@dataclass(frozen=True)
class BuiltinConfig:
    """Every default of the synthetic generator in one place."""

    trials_per_activity: int = 50
    sample_rate_hz: float = 60.0
    amplitude_log_std: float = 0.10  # trial-to-trial size variability (log-normal)
    duration_log_std: float = 0.08  # trial-to-trial tempo variability (log-normal)
    heading_range_rad: float = 0.3  # random yaw of the whole trial about the vertical through its start
    segment_shape_jitter: float = 0.08  # per-segment relative variability of displacement size and direction
    segment_tempo_jitter: float = 0.06  # per-segment tempo variability (log-normal)
    tremor_amplitude_m: float = 2e-4  # physiological tremor, ~0.2 mm (own choice; tremor is sub-millimetre)
    start_low: tuple = (0.30, -0.20, 0.05)
    start_high: tuple = (0.60, 0.20, 0.30)


def _loops(n_loops: float, radius_a: float, radius_b: float, plane: str, samples_per_loop: int = 120):
    """Offsets of `n_loops` ellipse loops starting at the origin, in the plane 'xy', 'xz' or 'yz'."""
    theta = np.linspace(0.0, 2 * np.pi * n_loops, max(int(samples_per_loop * n_loops), 8))
    first, second = radius_a * (np.cos(theta) - 1.0), radius_b * np.sin(theta)
    offsets = np.zeros((theta.size, 3))
    axes = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    offsets[:, axes[0]], offsets[:, axes[1]] = first, second
    return offsets


def _figure_eight(size_x: float, size_y: float):
    theta = np.linspace(0.0, 2 * np.pi, 300)
    offsets = np.zeros((theta.size, 3))
    offsets[:, 0] = size_x * np.sin(theta)
    offsets[:, 1] = size_y * np.sin(theta) * np.cos(theta)
    return offsets


def _arc(radius: float, plane: str, sweep: float = np.pi, down: bool = True):
    """A circular arc starting at the origin: a scoop (dips down first) or a hump."""
    theta = np.linspace(0.0, sweep, 200)
    sign = -1.0 if down else 1.0
    offsets = np.zeros((theta.size, 3))
    axes = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}[plane]
    offsets[:, axes[0]] = radius * (1.0 - np.cos(theta))
    offsets[:, axes[1]] = sign * radius * np.sin(theta)
    return offsets


# Each script gets a builder at the start point, an amplitude factor `a` and a tempo factor `d`.
def _spoon_pick(b, a, d):
    p = b.position
    b.reach(p + a * np.array([0.12, 0.0, -0.08]), 0.8 * d, angles_to=(0.0, 0.3, 0.0))
    b.via(
        b.position + a * np.array([0.03, 0.0, -0.015]),
        b.position + a * np.array([0.05, 0.0, 0.01]),
        0.4 * d,
        angles_to=(0.0, -0.2, 0.0),
    )
    b.reach(p + a * np.array([-0.05, 0.0, 0.22]), 1.0 * d)


def _fork_spear(b, a, d):
    p = b.position
    b.reach(p + a * np.array([0.20, 0.02, 0.0]), 0.9 * d, angles_to=(0.0, 0.8, 0.0))
    b.hold(0.2 * d)
    b.strike(b.position + a * np.array([0.0, 0.0, -0.07]), 0.22 * d, exponent=2.0)
    b.hold(0.3 * d)
    b.reach(b.position + a * np.array([-0.05, 0.0, 0.14]), 0.6 * d)


def _measuring_cup_scoop_pour(b, a, d):
    p = b.position
    b.reach(p + a * np.array([0.10, 0.0, -0.12]), 0.8 * d)
    b.curve(a * _arc(0.05, "xz"), 0.7 * d, angles_to=(0.0, -0.6, 0.0))
    b.reach(b.position + a * np.array([0.0, 0.0, 0.20]), 0.8 * d)
    b.reach(b.position + a * np.array([0.0, 0.25, 0.0]), 1.0 * d)
    b.hold(1.0 * d, angles_to=(1.8, -0.6, 0.0))
    b.hold(0.6 * d, angles_to=(0.0, 0.0, 0.0))


def _spoon_scoop_pour(b, a, d):
    p = b.position
    b.reach(p + a * np.array([0.06, 0.0, -0.07]), 0.55 * d)
    b.curve(a * _arc(0.025, "xz"), 0.4 * d, angles_to=(0.0, -0.4, 0.0))
    b.reach(b.position + a * np.array([0.0, 0.0, 0.09]), 0.5 * d)
    b.reach(b.position + a * np.array([0.0, -0.12, 0.0]), 0.6 * d)
    b.hold(0.6 * d, angles_to=(-1.4, -0.4, 0.0))


def _pizza_wheel(b, a, d):
    p = b.position
    b.reach(p + a * np.array([0.10, 0.0, -0.06]), 0.6 * d)
    for k in range(4):
        b.reach(b.position + a * np.array([0.20 if k % 2 == 0 else -0.20, 0.0, 0.0]), 0.5 * d)
    b.reach(b.position + a * np.array([0.0, 0.0, 0.08]), 0.4 * d)


def _hammer(b, a, d):
    base = b.position
    for _ in range(4):
        b.reach(base + a * np.array([-0.03, 0.0, 0.15]), 0.5 * d, angles_to=(0.0, -0.9, 0.0))
        b.strike(base, 0.14 * d, exponent=2.5, angles_to=(0.0, 0.0, 0.0))
        b.hold(0.1 * d)
    b.reach(base + a * np.array([-0.08, 0.0, 0.10]), 0.6 * d)


def _hand_wipe(b, a, d):
    b.curve(a * _loops(3, 0.12, 0.06, "xy"), 3.6 * d)


def _stir_cup(b, a, d):
    b.reach(b.position + a * np.array([0.05, 0.0, -0.08]), 0.6 * d)
    b.curve(a * _loops(5, 0.03, 0.03, "xy"), 3.0 * d)
    b.reach(b.position + a * np.array([0.0, 0.0, 0.10]), 0.6 * d)


def _place_object(b, a, d):
    p = b.position
    b.holding()
    target = p + a * np.array([0.05, 0.30, -0.02])
    b.via(p + a * np.array([0.03, 0.15, 0.18]), target + np.array([0.0, 0.0, 0.02]), 1.4 * d)
    b.reach(target, 0.7 * d)
    b.release(0.3 * d)


def _paint(b, a, d):
    for _ in range(3):
        start = b.position
        b.curve(a * _arc(0.6, "xz", sweep=0.4, down=False)[:, [0, 1, 2]] * np.array([0.1, 1.0, 1.0]), 0.8 * d)
        b.via(b.position + a * np.array([-0.06, 0.0, -0.12]), start + a * np.array([0.0, 0.05, 0.0]), 0.6 * d)


def _sweep(b, a, d):
    for _ in range(4):
        start = b.position
        b.curve(a * _arc(0.35, "xy", sweep=0.8, down=False) * np.array([-1.0, 1.0, 1.0]), 0.6 * d)
        b.via(b.position + a * np.array([0.15, 0.0, 0.10]), start + a * np.array([0.0, 0.03, 0.0]), 0.5 * d)


def _brush_powder(b, a, d):
    b.reach(b.position + a * np.array([0.08, 0.0, -0.05]), 0.5 * d)
    for _ in range(6):
        start = b.position
        b.reach(start + a * np.array([0.0, 0.08, 0.0]), 0.28 * d)
        b.via(b.position + a * np.array([0.0, -0.04, 0.02]), start + a * np.array([0.01, 0.0, 0.0]), 0.22 * d)


def _unlock_key(b, a, d):
    b.reach(b.position + a * np.array([0.25, 0.0, 0.03]), 1.0 * d)
    b.reach(b.position + a * np.array([0.03, 0.0, 0.0]), 0.8 * d)
    b.hold(0.8 * d, angles_to=(1.5, 0.0, 0.0))
    b.hold(0.6 * d, angles_to=(0.0, 0.0, 0.0))
    b.reach(b.position + a * np.array([-0.10, 0.0, 0.0]), 0.6 * d)


def _file_wood(b, a, d):
    for k in range(5):
        sign = 1.0 if k % 2 == 0 else -1.0
        b.via(
            b.position + a * np.array([sign * 0.075, 0.0, -0.012]),
            b.position + a * np.array([sign * 0.15, 0.0, 0.0]),
            0.7 * d,
        )


def _flip_bread(b, a, d):
    b.reach(b.position + a * np.array([0.10, 0.0, -0.01]), 0.5 * d)
    b.via(
        b.position + a * np.array([0.02, 0.0, 0.18]),
        b.position + a * np.array([0.06, 0.0, 0.04]),
        0.5 * d,
        angles_to=(np.pi, 0.0, 0.0),
    )
    b.reach(b.position + a * np.array([0.0, 0.0, -0.05]), 0.4 * d)


def _pour_pitcher(b, a, d):
    b.reach(b.position + a * np.array([0.0, 0.0, 0.15]), 0.8 * d)
    b.reach(b.position + a * np.array([0.30, 0.05, 0.0]), 1.2 * d)
    b.reach(b.position + a * np.array([0.03, 0.0, -0.01]), 1.5 * d, angles_to=(0.0, 1.2, 0.0))
    b.reach(b.position + a * np.array([-0.03, 0.0, 0.01]), 0.8 * d, angles_to=(0.0, 0.0, 0.0))
    b.reach(b.position + a * np.array([0.0, 0.0, -0.15]), 0.8 * d)


def _cut_knife(b, a, d):
    for k in range(6):
        sign = 1.0 if k % 2 == 0 else -1.0
        b.reach(b.position + a * np.array([sign * 0.06, 0.0, -0.006]), 0.35 * d)


def _screw_driver(b, a, d):
    b.reach(b.position + a * np.array([0.20, 0.0, -0.05]), 0.9 * d)
    for k in range(4):
        b.reach(
            b.position + a * np.array([0.005, 0.0, 0.0]),
            0.5 * d,
            angles_to=(b.angles[0] + (np.pi / 2 if k % 2 == 0 else -np.pi / 2), 0.0, 0.0),
        )


def _whisk_bowl(b, a, d):
    loops = _loops(8, 0.04, 0.035, "xz", samples_per_loop=60)
    b.curve(a * loops, 2.4 * d)


def _roll_dough(b, a, d):
    for k in range(3):
        b.reach(b.position + a * np.array([0.25, 0.0, 0.0]), 1.0 * d)
        b.reach(b.position + a * np.array([-0.25, 0.0, 0.0]), 1.0 * d)


def _scrape_bowl(b, a, d):
    for _ in range(3):
        start = b.position
        b.curve(a * _arc(0.08, "xz"), 0.8 * d)
        b.reach(start, 0.5 * d)


def _ladle_soup(b, a, d):
    b.reach(b.position + a * np.array([0.05, 0.0, -0.15]), 0.8 * d)
    b.curve(a * _arc(0.04, "xz"), 0.6 * d)
    b.reach(b.position + a * np.array([-0.05, 0.0, 0.30]), 1.0 * d)
    b.reach(b.position + a * np.array([0.0, 0.20, -0.05]), 0.8 * d)
    b.hold(0.8 * d, angles_to=(0.0, 1.3, 0.0))


def _shake_salt(b, a, d):
    b.reach(b.position + a * np.array([0.15, 0.0, 0.08]), 0.7 * d, angles_to=(0.0, 2.5, 0.0))
    for k in range(8):
        b.reach(b.position + a * np.array([0.0, 0.0, -0.04 if k % 2 == 0 else 0.04]), 0.22 * d)


def _draw_circle(b, a, d):
    b.curve(a * _loops(1, 0.10, 0.10, "yz", samples_per_loop=300), 2.0 * d)


def _draw_figure_eight(b, a, d):
    b.curve(a * _figure_eight(0.15, 0.14), 3.0 * d)


def _erase_board(b, a, d):
    b.curve(a * _loops(3, 0.12, 0.08, "yz"), 3.0 * d)
    b.reach(b.position + a * np.array([-0.10, 0.0, -0.10]), 0.7 * d)


def _spread_butter(b, a, d):
    for _ in range(4):
        start = b.position
        b.reach(start + a * np.array([0.0, 0.10, 0.0]), 0.4 * d, angles_to=(0.3, 0.0, 0.0))
        b.via(
            b.position + a * np.array([0.0, -0.05, 0.04]),
            start + a * np.array([0.02, 0.0, 0.0]),
            0.4 * d,
            angles_to=(0.0, 0.0, 0.0),
        )


def _peel_vegetable(b, a, d):
    for _ in range(5):
        start = b.position
        b.reach(start + a * np.array([-0.02, 0.0, -0.10]), 0.35 * d)
        b.via(b.position + a * np.array([0.05, 0.0, 0.05]), start + a * np.array([0.0, 0.01, 0.0]), 0.4 * d)


def _tong_pick(b, a, d):
    b.reach_to_grasp(b.position + a * np.array([0.25, 0.0, -0.05]), 1.0 * d)
    b.hold(0.5 * d)
    b.reach(b.position + a * np.array([0.0, 0.0, 0.15]), 0.7 * d)
    b.reach(b.position + a * np.array([0.0, -0.20, 0.0]), 0.9 * d)
    b.reach(b.position + a * np.array([0.0, 0.0, -0.10]), 0.6 * d)
    b.release(0.3 * d)


# How far above an object's top the hand passes (own choice: a few centimetres, as when reaching over a
# mug; the motor-control studies of obstacle avoidance report clearances of this order).
OBSTACLE_CLEARANCE_M = 0.03


def _reach_over(b, a, d, rest_height, obstacle_ahead, obstacle_height, target_ahead, target_height):
    """From rest `rest_height` above the table, over an object standing `obstacle_ahead` in front (its top
    `obstacle_height` above the table) to a point `target_ahead` in front at `target_height`; the
    distances scale with the trial's amplitude `a`, the object's size does not. Ends touching the target."""
    p = b.position
    table = p[2] - a * rest_height
    base = np.array([p[0] + a * obstacle_ahead, p[1], table])
    top = base + np.array([0.0, 0.0, obstacle_height])
    b.obstacle(base, top)
    via = top + np.array([0.0, 0.0, OBSTACLE_CLEARANCE_M])
    b.reach_via(via, np.array([p[0] + a * target_ahead, p[1], table + target_height]), 1.1 * d)
    b.hold(0.3 * d)


def _reach_into_box(b, a, d):  # over a storage box's near side (12 cm) to its floor
    _reach_over(b, a, d, 0.16, 0.16, 0.12, 0.24, 0.01)


def _reach_over_mug(b, a, d):  # over a mug (9.5 cm) to the table behind it
    _reach_over(b, a, d, 0.14, 0.14, 0.095, 0.26, 0.0)


def _reach_into_pot(b, a, d):  # over a cooking pot's rim (15 cm, above the resting hand) to its bottom
    _reach_over(b, a, d, 0.12, 0.12, 0.15, 0.22, 0.02)


def _mash_potato(b, a, d):
    for _ in range(6):
        b.reach(b.position + a * np.array([0.0, 0.0, -0.06]), 0.4 * d)
        b.reach(b.position + a * np.array([0.005, 0.0, 0.06]), 0.4 * d)


def _ice_cream_scoop(b, a, d):
    b.reach(b.position + a * np.array([0.10, 0.0, -0.04]), 0.6 * d)
    b.curve(a * _arc(0.06, "xz"), 1.0 * d, angles_to=(0.0, -1.0, 0.0))
    b.reach(b.position + a * np.array([-0.05, 0.0, 0.15]), 0.7 * d)


def _drink_cup(b, a, d):
    p = b.position
    b.via(p + a * np.array([-0.05, 0.0, 0.20]), p + a * np.array([-0.25, 0.0, 0.30]), 1.2 * d)
    b.hold(1.0 * d, angles_to=(0.0, -1.0, 0.0))
    b.via(p + a * np.array([-0.05, 0.0, 0.20]), p + a * np.array([0.0, 0.0, 0.01]), 1.2 * d, angles_to=(0.0, 0.0, 0.0))


def _knock_door(b, a, d):
    b.reach(b.position + a * np.array([0.20, 0.0, 0.10]), 0.9 * d)
    for _ in range(4):
        b.strike(b.position + a * np.array([0.03, 0.0, 0.0]), 0.1 * d, exponent=2.0)
        b.reach(b.position + a * np.array([-0.03, 0.0, 0.0]), 0.2 * d)


_SCRIPTS = {
    "spoon-pick": _spoon_pick,
    "fork-spear": _fork_spear,
    "measuring-cup-scoop-pour": _measuring_cup_scoop_pour,
    "spoon-scoop-pour": _spoon_scoop_pour,
    "pizza-wheel": _pizza_wheel,
    "hammer": _hammer,
    "hand-wipe": _hand_wipe,
    "stir-cup": _stir_cup,
    "place-object": _place_object,
    "paint": _paint,
    "sweep": _sweep,
    "brush-powder": _brush_powder,
    "unlock-key": _unlock_key,
    "file-wood": _file_wood,
    "flip-bread": _flip_bread,
    "pour-pitcher": _pour_pitcher,
    "cut-knife": _cut_knife,
    "screw-driver": _screw_driver,
    "whisk-bowl": _whisk_bowl,
    "roll-dough": _roll_dough,
    "scrape-bowl": _scrape_bowl,
    "ladle-soup": _ladle_soup,
    "shake-salt": _shake_salt,
    "draw-circle": _draw_circle,
    "draw-figure-eight": _draw_figure_eight,
    "erase-board": _erase_board,
    "spread-butter": _spread_butter,
    "peel-vegetable": _peel_vegetable,
    "tong-pick": _tong_pick,
    "mash-potato": _mash_potato,
    "ice-cream-scoop": _ice_cream_scoop,
    "drink-cup": _drink_cup,
    "knock-door": _knock_door,
}
_OBSTACLE_SCRIPTS = {
    "reach-into-box": _reach_into_box,
    "reach-over-mug": _reach_over_mug,
    "reach-into-pot": _reach_into_pot,
}

BUILTIN_ACTIVITIES: tuple[str, ...] = tuple(_SCRIPTS)
GRASP_ACTIVITIES: tuple[str, ...] = ("tong-pick", "place-object")
OBSTACLE_ACTIVITIES: tuple[str, ...] = tuple(_OBSTACLE_SCRIPTS)
_ALL_SCRIPTS = {**_SCRIPTS, **_OBSTACLE_SCRIPTS}
ALL_ACTIVITIES: tuple[str, ...] = tuple(_ALL_SCRIPTS)  # the index seeds each activity's generator


def _euler_to_wxyz(angles: np.ndarray, heading: float) -> np.ndarray:
    # extrinsic x-y-z angles: a heading about world z after them just adds to the yaw
    xyzw = Rotation.from_euler("xyz", angles + np.array([0.0, 0.0, heading])).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def synthesize_trial(
    activity: str, rng: np.random.Generator, config: BuiltinConfig = BuiltinConfig(), index: int = 0, seed: int = 0
) -> Trial:
    """One synthetic trial of `activity` (see the module docstring: a stand-in, not recorded data)."""
    if activity not in _ALL_SCRIPTS:
        raise ValueError(f"activity {activity!r} is not built in; expected one of {', '.join(ALL_ACTIVITIES)}")
    start = rng.uniform(config.start_low, config.start_high)
    amplitude = float(np.exp(rng.normal(0.0, config.amplitude_log_std)))
    tempo = float(np.exp(rng.normal(0.0, config.duration_log_std)))
    heading = float(rng.uniform(-config.heading_range_rad, config.heading_range_rad))
    builder = StrokeBuilder(start, config.sample_rate_hz, rng, config.segment_shape_jitter, config.segment_tempo_jitter)
    _ALL_SCRIPTS[activity](builder, amplitude, tempo)
    positions, angles = builder.result()
    grip, held = builder.grasp_channel()
    obstacle = builder.obstacle_channel()
    c, s = np.cos(heading), np.sin(heading)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    positions = start + (positions - start) @ yaw.T
    if obstacle is not None:
        obstacle = start + (obstacle - start) @ yaw.T
    positions = positions + tremor(len(positions), config.sample_rate_hz, rng, config.tremor_amplitude_m)
    time = np.arange(len(positions)) / config.sample_rate_hz
    return Trial(
        time=time,
        position=positions,
        orientation=_euler_to_wxyz(angles, heading),
        force=None,
        torque=None,
        activity=activity,
        source=f"builtin(seed={seed})/{activity}/{index}",
        grip=grip,
        held=held,
        obstacle=obstacle,
    )


def builtin_dataset(
    seed: int = 0,
    trials_per_activity: int | None = None,
    activities=None,
    config: BuiltinConfig = BuiltinConfig(),
    progress=None,
) -> Dataset:
    """The synthetic stand-in ADL set: `trials_per_activity` trials of each built-in activity.

    Each activity draws from its own generator seeded by (seed, activity index in ALL_ACTIVITIES), so a
    subset gives the same trials as the full set; `activities` may name OBSTACLE_ACTIVITIES too. `progress`, if given, wraps the activity iterable (e.g. tqdm)."""
    count = config.trials_per_activity if trials_per_activity is None else int(trials_per_activity)
    if count < 1:
        raise ValueError(f"trials_per_activity: expected >= 1, got {count}")
    names = list(BUILTIN_ACTIVITIES if activities is None else activities)
    for name in names:
        if name not in _ALL_SCRIPTS:
            raise ValueError(f"activities: {name!r} is not built in; expected names from ALL_ACTIVITIES")
    iterable = progress(names) if progress is not None else names
    trials = {}
    for name in iterable:
        rng = np.random.default_rng([seed, ALL_ACTIVITIES.index(name)])
        trials[name] = [synthesize_trial(name, rng, config, index=i, seed=seed) for i in range(count)]
    return Dataset(trials, source=f"builtin(seed={seed})")
