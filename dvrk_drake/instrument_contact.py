"""The PSM instrument as capsules, checked against boxes analytically (stations without SceneGraph queries).

The instrument's parts follow its collision geometry (``dvrk_drake.urdf_builder``): the shaft from DH frame 3
(the instrument adaptor) to frame 4 (the wrist-pitch axis), the wrist from frame 4 to frame 6 (the wrist-yaw
axis, the control point), and two fingers from frame 6, each ``PSM_JAW_TIP_OFFSET`` long along the closed jaw's
direction turned by +-jaw/2 about the wrist-yaw axis (closed, both end at the jaw tip). Each part is a segment
with a radius; a part touches a box when the segment's distance to the box is below its radius.
:func:`segment_box_distance` is exact (the squared distance of a point moving along a segment to a box is a
convex piecewise quadratic, minimised on each of its pieces).
"""

from __future__ import annotations

import math

import numpy as np

from dvrk_drake import kinematics
from dvrk_drake.urdf_builder import PSM_FINGER_OFFSET, PSM_FINGER_THICKNESS, PSM_FINGER_WIDTH

INSTRUMENT_PARTS = ("shaft", "wrist", "finger_1", "finger_2")
# Which of psm_instrument_points' points each part runs between.
_FROM, _TO = [0, 1, 2, 2], [1, 2, 3, 4]
_LINKS = kinematics.PSM_MODEL
_FINGER = kinematics.PSM_JAW_TIP_OFFSET
# Where the tool tip's z axis (the closed jaw's direction) sits in the wrist-yaw frame's 12 floats.
_CLOSED_ENTRIES = kinematics._PSM_Z_ENTRIES
# A capsule on the finger's segment (in the plane through the wrist-yaw point) holding its box, which sits
# PSM_FINGER_OFFSET along the wrist-yaw axis, on either side.
FINGER_RADIUS = math.hypot(0.5 * PSM_FINGER_WIDTH, PSM_FINGER_OFFSET + 0.5 * PSM_FINGER_THICKNESS)


def psm_instrument_points(q, jaw: float, finger_inset: float = 0.0) -> list:
    """[adaptor (frame 3), wrist pitch (frame 4), wrist yaw (frame 6), finger 1 tip, finger 2 tip] in the RCM
    frame, as lists of 3 floats, for PSM joints `q` (6 floats) and jaw angle `jaw` (rad); the finger points
    `finger_inset` short of the tips (a capsule of that radius then ends at the tip)."""
    array = np.asarray(q, dtype=float)
    values = array.reshape(-1).tolist()
    if array.shape != (6,) or not all(map(math.isfinite, values)) or not math.isfinite(jaw):
        raise ValueError(f"q, jaw: expected 6 finite PSM joint values and a finite jaw angle, got {q!r}, {jaw!r}")
    # Memoised: the task's jaw tip of the same joints computed it (None where the tooltip has no float path).
    frame6 = kinematics._psm_chain_of(array) or kinematics._chain_single(_LINKS, values)
    frame3 = kinematics._chain_single(_LINKS, values[:3])
    frame4 = kinematics._chain_single(_LINKS, values[3:4], first=3, frame=frame3)
    z6, p6 = frame6[6:9], frame6[9:12]
    if _CLOSED_ENTRIES is not None:  # the tool tip's z: unit, normal to z6
        closed = [sign * frame6[index] for index, sign in _CLOSED_ENTRIES]
    else:
        closed = [(t - p) / _FINGER for t, p in zip(kinematics.psm_jaw_tip_position(np.array(values)), p6)]
    # z6 x closed: where the fingers turn, in the plane normal to the wrist-yaw axis.
    side = (
        z6[1] * closed[2] - z6[2] * closed[1],
        z6[2] * closed[0] - z6[0] * closed[2],
        z6[0] * closed[1] - z6[1] * closed[0],
    )
    length = _FINGER - finger_inset
    c, s = math.cos(0.5 * jaw) * length, math.sin(0.5 * jaw) * length
    fingers = [[p + c * d + sign * s * e for p, d, e in zip(p6, closed, side)] for sign in (1.0, -1.0)]
    return [list(frame3[9:12]), list(frame4[9:12]), list(p6), *fingers]


def swept_parts_touch_boxes(previous, current, radii, boxes, samples: int = 5) -> list:
    """Per box (rows of 7 floats: centre, half sizes, yaw), whether any part touches it anywhere along the step
    from `previous` to `current` (psm_instrument_points' 5 points each, world): each point moves on a straight
    line, sampled at `samples` positions, and at each a part (its radius in `radii`, INSTRUMENT_PARTS order)
    touches a box when its segment's distance to it is below the radius. A float bound (the step's parts, the
    shaft cut where it rises above every box, against each box's world bounding box) passes only the boxes
    that may be touched to the exact distance."""
    if not boxes:
        return []
    reach = max(radii)
    z_top = max(box[2] + box[5] for box in boxes) + reach  # nothing above this touches a box
    touched = [False] * len(boxes)
    if min(point[2] for points in (previous, current) for point in points) > z_top:
        return touched
    bound = [math.inf, math.inf, math.inf, -math.inf, -math.inf, -math.inf]
    for points in (previous, current):
        adaptor, wrist = points[0], points[1]
        kept = list(points[1:])
        if wrist[2] <= z_top < adaptor[2]:  # the shaft's part below z_top
            t = (z_top - wrist[2]) / (adaptor[2] - wrist[2])
            kept.append([w + t * (a - w) for w, a in zip(wrist, adaptor)])
        elif adaptor[2] <= z_top:
            kept.append(adaptor)
        for axis in range(3):
            values = [point[axis] for point in kept]
            bound[axis] = min(bound[axis], *values)
            bound[axis + 3] = max(bound[axis + 3], *values)
    along = [k / (samples - 1) for k in range(samples)] if samples > 1 else [1.0]
    for k, (cx, cy, cz, hx, hy, hz, yaw) in enumerate(boxes):
        c, s = math.cos(yaw), math.sin(yaw)
        ex, ey = abs(c) * hx + abs(s) * hy + reach, abs(s) * hx + abs(c) * hy + reach
        if not (
            cx - ex <= bound[3]
            and bound[0] <= cx + ex
            and cy - ey <= bound[4]
            and bound[1] <= cy + ey
            and cz - hz - reach <= bound[5]
            and bound[2] <= cz + hz + reach
        ):
            continue
        half = (hx, hy, hz)
        before, after = (
            [((x - cx) * c + (y - cy) * s, (y - cy) * c - (x - cx) * s, z - cz) for x, y, z in points]
            for points in (previous, current)
        )
        for i, j, r in zip(_FROM, _TO, radii):
            # The part's four end positions bound where it goes this step: a part clear of the grown box is.
            ends = (before[i], before[j], after[i], after[j])
            if any(
                min(end[axis] for end in ends) > half[axis] + r or max(end[axis] for end in ends) < -half[axis] - r
                for axis in range(3)
            ):
                continue
            if any(
                _segment_box_distance_squared(
                    [p + f * (q - p) for p, q in zip(before[i], after[i])],
                    [p + f * (q - p) for p, q in zip(before[j], after[j])],
                    half,
                    r,
                )
                < r * r
                for f in along
            ):
                touched[k] = True
                break
    return touched


def _segment_box_distance_squared(a, b, half, grow: float) -> float:
    """Squared distance from segment a -> b to the box |x_i| <= half_i (its own frame), exact; math.inf when
    the segment misses the box grown by `grow` on every side (a slab test decides that first)."""
    d = [q - p for p, q in zip(a, b)]
    enter, leave = 0.0, 1.0
    for p, v, h in zip(a, d, half):
        h += grow
        if v == 0.0:
            if abs(p) > h:
                return math.inf
            continue
        t1, t2 = (-h - p) / v, (h - p) / v
        if t1 > t2:
            t1, t2 = t2, t1
        enter, leave = max(enter, t1), min(leave, t2)
        if enter > leave:
            return math.inf
    # A point moving along the segment: its squared distance to the box is a convex piecewise quadratic in t,
    # with pieces ending where a coordinate crosses a face plane; the minimum of each piece's quadratic,
    # kept within the piece, gives the exact minimum.
    ends = [0.0, 1.0]
    for p, v, h in zip(a, d, half):
        if v != 0.0:
            ends += [t for t in ((-h - p) / v, (h - p) / v) if 0.0 < t < 1.0]
    ends.sort()
    best = math.inf
    for low, high in zip(ends, ends[1:]):
        middle = 0.5 * (low + high)
        slope_offset, curvature = 0.0, 0.0
        for p, v, h in zip(a, d, half):
            x = p + middle * v
            if x > h:
                slope_offset += v * (p - h)
                curvature += v * v
            elif x < -h:
                slope_offset += v * (p + h)
                curvature += v * v
        t = min(max(-slope_offset / curvature, low), high) if curvature > 0.0 else low
        total = 0.0
        for p, v, h in zip(a, d, half):
            gap = abs(p + t * v) - h
            if gap > 0.0:
                total += gap * gap
        best = min(best, total)
    return best


def segment_box_distance(start, end, box) -> float:
    """Exact distance (m; 0 where they meet) of the segment start -> end (world) to the box [centre 3, half
    sizes 3, yaw about world z]: the exact test the swept check runs, in the world frame."""
    cx, cy, cz, hx, hy, hz, yaw = (float(v) for v in box)
    c, s = math.cos(yaw), math.sin(yaw)
    a, b = (((x - cx) * c + (y - cy) * s, (y - cy) * c - (x - cx) * s, z - cz) for x, y, z in (start, end))
    return math.sqrt(_segment_box_distance_squared(a, b, (hx, hy, hz), math.inf))
