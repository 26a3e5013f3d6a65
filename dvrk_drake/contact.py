"""Contact measured by SceneGraph: the instrument's collision geometry against the scene's.

The models' collision geometry (``dvrk_drake.urdf_builder``: the instrument's shaft, wrist and fingers, the
table, the tray, the peg board) and every scene part's boxes (``ScenePartsSource``: gauze, needle, block,
cubes, no-go boxes) are SceneGraph geometry with the proximity role; the plant registers none of it and
applies no contact force, and ``dvrk_drake.plant`` filters every pair (``exclude_all_collisions``).

One query per control period: measured contact costs about 4 % of a multibody scene-task step (measured
against the analytic check in the same process).

* :class:`ContactStation`: the simulated station with one more output in multibody mode,
  ``geometry_query`` (SceneGraph's QueryObject), whose collision filters let through exactly the pairs of
  the instrument with any other geometry: one ``ComputeSignedDistancePairwiseClosestPoints`` call per
  control period finds what the instrument touches (:class:`MeasuredContact`). Kinematic and hardware
  stations have no such port (their tasks keep their analytic contact).
* :class:`GeometryProbe`: a kinematic station of its own for reset-time distances (per pair, with
  ``ComputeSignedDistancePairClosestPoints``, the one distance query that ignores collision filters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, QueryObject, Role
from pydrake.math import RigidTransform

from dvrk_drake.scenario import DvrkScenario, SimulatedDriver
from dvrk_drake.station import Station, make_station
from dvrk_drake.urdf_builder import PSM_COLLIDING_LINKS


class ContactStation(Station):
    """`Station` exporting SceneGraph's query output as ``geometry_query`` in multibody mode, with the pairs
    of the instrument and any other geometry let through SceneGraph's collision filters."""

    def __init__(self, scenario: DvrkScenario, meshcat=None):
        super().__init__(scenario, meshcat, export_geometry_query=True)
        instrument = instrument_geometries(self)
        others = set(self.scene_graph.model_inspector().GetAllGeometryIds(Role.kProximity)) - set(instrument)
        self.scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().AllowBetween(GeometrySet(instrument), GeometrySet(list(others)))
        )

    def measured_contact(self, bodies) -> MeasuredContact:
        """The instrument against `bodies` (lists of GeometryId), measured on this station's query."""
        return MeasuredContact(instrument_geometries(self), [list(body) for body in bodies])


def make_contact_station(scenario: DvrkScenario | None = None, meshcat=None, arms=None):
    """`make_station`, with a :class:`ContactStation` for a simulated scenario."""
    scenario = scenario or DvrkScenario()
    return make_station(scenario, meshcat, arms) if scenario.hardware else ContactStation(scenario, meshcat)


def body_geometries(station: Station, model: str, bodies) -> list:
    """Proximity geometries of the named bodies of model instance `model` ('psm', 'tray_pad', ...)."""
    plant = station.plant
    instance = plant.GetModelInstanceByName(model)
    inspector = station.scene_graph.model_inspector()
    found = []
    for name in bodies:
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(name, instance).index())
        found += inspector.GetGeometries(frame, Role.kProximity)
    if not found:
        raise ValueError(f"{model} bodies {list(bodies)}: no collision geometry (regenerate models/)")
    return found


def instrument_geometries(station: Station) -> list:
    """The PSM instrument's collision geometry: shaft, wrist and fingers."""
    return body_geometries(station, "psm", PSM_COLLIDING_LINKS)


def tray_geometries(station: Station) -> list:
    """The tray's collision geometry (plate, pad, walls)."""
    return body_geometries(station, "tray_pad", ["tray_pad"])


def peg_board_geometries(station: Station) -> list:
    """The peg board's collision geometry (the board and its pegs)."""
    return body_geometries(station, "peg_board", ["peg_board"])


def part_geometry(station: Station, name: str):
    """The proximity geometry of the scene part `name` ('target', 'obstacle_0', ...)."""
    parts = station.scene_parts
    for part, geometry in zip(parts.parts, parts.geometry_ids):
        if part.name == name:
            return geometry
    raise ValueError(f"scene part {name!r}: expected one of {[part.name for part in parts.parts]}")


def box_of(station: Station, geometry) -> np.ndarray:
    """[centre 3, half sizes 3, yaw] (world) of an anchored plant box geometry (the tray pad, a peg), the
    analytic contact check's box layout."""
    inspector = station.scene_graph.model_inspector()
    shape = inspector.GetShape(geometry)
    plant = station.plant
    body = plant.GetBodyFromFrameId(inspector.GetFrameId(geometry))
    X_W_body = plant.CalcRelativeTransform(plant.CreateDefaultContext(), plant.world_frame(), body.body_frame())
    X_W_box = X_W_body @ RigidTransform(inspector.GetPoseInFrame(geometry))
    R = X_W_box.rotation().matrix()
    if abs(R[2, 2] - 1.0) > 1e-9:
        raise ValueError("box_of: the box is not upright")
    half = 0.5 * np.array([shape.width(), shape.depth(), shape.height()])
    return np.concatenate((X_W_box.translation(), half, [np.arctan2(R[1, 0], R[0, 0])]))


@dataclass
class MeasuredContact:
    """The instrument's geometries and, per contact body, the body's geometries (lists of GeometryId)."""

    instrument: list
    bodies: list

    def __post_init__(self):
        self._instrument = set(self.instrument)
        self._bodies_of = {}  # geometry -> the indices of the bodies it belongs to
        for k, body in enumerate(self.bodies):
            for geometry in body:
                self._bodies_of.setdefault(geometry, []).append(k)

    def distances(self, query: QueryObject) -> np.ndarray:
        """Signed distance (m; negative in penetration) from the instrument to each body, pair by pair
        (ignores collision filters)."""
        return np.array(
            [
                min(
                    query.ComputeSignedDistancePairClosestPoints(tool, other).distance
                    for tool in self.instrument
                    for other in body
                )
                for body in self.bodies
            ]
        )

    def touched(self, query: QueryObject) -> np.ndarray:
        """Per body: the instrument touches or penetrates it (signed distance <= 0). One query over the pairs
        SceneGraph's filters let through: a :class:`ContactStation`'s query, which lets through the
        instrument's pairs (on a station that filters them, nothing is ever touched)."""
        touched = np.zeros(len(self.bodies), dtype=bool)
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(max_distance=0.0):
            other = pair.id_B if pair.id_A in self._instrument else pair.id_A
            if pair.id_A in self._instrument or pair.id_B in self._instrument:
                touched[self._bodies_of.get(other, [])] = True
        return touched


class GeometryProbe:
    """A kinematic station of its own (never the task's, which may drive a real arm) for reset-time
    questions: how far the instrument at given joints is from no-go boxes placed at given poses."""

    def __init__(self, plant_config):
        self.station = make_station(DvrkScenario(driver=SimulatedDriver(mode="kinematic"), plant=plant_config))
        self.context = self.station.CreateDefaultContext()
        obstacles = [part.name for part in self.station.scene_parts.parts if part.name.startswith("obstacle_")]
        self.contact = MeasuredContact(
            instrument_geometries(self.station), [[part_geometry(self.station, name)] for name in obstacles]
        )

    def obstacle_distances(self, psm_q, obstacles) -> np.ndarray:
        """Signed distance (m) from the instrument at PSM joints `psm_q` (jaw closed) to each no-go box,
        the boxes at the world poses `obstacles` (RigidTransforms, SceneConfig.obstacle_sizes order)."""
        station = self.station
        station.set_arm_positions(self.context, psm_q=psm_q, jaw=0.0)
        parts = station.scene_parts
        parts.set_poses(station.GetMutableSubsystemContext(parts, self.context), obstacles=obstacles)
        scene_graph = station.scene_graph
        query = scene_graph.get_query_output_port().Eval(station.GetSubsystemContext(scene_graph, self.context))
        return self.contact.distances(query)
