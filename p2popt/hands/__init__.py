"""Hand models: built-in XHand, Inspire and Allegro, and any URDF with a YAML configuration."""

from p2popt.hands.loader import BUILTIN_HANDS, build_hand, builtin_hand_names, load_hand, resolve_mesh_uri
from p2popt.hands.model import FINGER_ORDER, CollisionShape, Finger, Hand

__all__ = [
    "BUILTIN_HANDS",
    "FINGER_ORDER",
    "CollisionShape",
    "Finger",
    "Hand",
    "build_hand",
    "builtin_hand_names",
    "load_hand",
    "resolve_mesh_uri",
]
