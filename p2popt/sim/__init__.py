"""Physics validation of grasps in MuJoCo (DexGraspBench protocol) — see :mod:`p2popt.sim.validate`."""

from p2popt.sim.motion import GraspMotion, Waypoint, motion_from_grasp
from p2popt.sim.params import FREE_DIRECTIONS, PROTOCOLS, TABLE_DIRECTIONS, SceneParams
from p2popt.sim.scene import Scene, build_scene
from p2popt.sim.validate import DirectionOutcome, GraspSimulator, ValidationOutcome, validate_grasps

__all__ = [
    "FREE_DIRECTIONS",
    "PROTOCOLS",
    "TABLE_DIRECTIONS",
    "DirectionOutcome",
    "GraspMotion",
    "GraspSimulator",
    "Scene",
    "SceneParams",
    "ValidationOutcome",
    "Waypoint",
    "build_scene",
    "motion_from_grasp",
    "validate_grasps",
]
