"""Precision or power? A geometric switch rule (a learned switcher comes later).

Rule: an object is grasped **precisely** (thumb-index pinch) when

    ``min_width + APERTURE_CLEARANCE <= aperture``            (it fits between thumb and index)
    and (``max_extent <= SMALL_EXTENT`` or ``min_width <= THIN_WIDTH``)   (it is small or thin)

and with a **power** grasp (all fingers and the palm) otherwise. ``min_width`` is the object's
smallest width over its convex hull's facet normals (:attr:`~p2popt.objects.GraspObject.min_width`:
the thickness a pinch closes on), ``max_extent`` the largest side of its bounding box and
``aperture`` the hand's largest thumb-index pad distance along its ``pinch`` -> ``open`` postures
(:func:`thumb_index_aperture`: 169 mm for xhand, 214 mm for allegro, 113 mm for inspire).

Thresholds (metres): ``THIN_WIDTH`` = 20 mm (a pen, an AA battery, a slice of toast: a pinch across
the thin direction holds them, while a wrap cannot close around them), ``SMALL_EXTENT`` = 40 mm
(screws, nuts, dice, coins: the palm cannot take part), ``APERTURE_CLEARANCE`` = 10 mm (the
pre-grasp opens the pinch by 15 mm in total; at least 10 mm of it must fit).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from p2popt.hands.model import Hand
from p2popt.objects import GraspObject

#: Objects at most this wide across their thinnest direction are thin [m].
THIN_WIDTH = 20e-3
#: Objects whose largest bounding-box side is at most this are small [m].
SMALL_EXTENT = 40e-3
#: The thumb-index aperture must exceed the object's smallest width by this [m].
APERTURE_CLEARANCE = 10e-3


@dataclass(frozen=True)
class Classification:
    """The grasp mode chosen for an object and the figures behind it (lengths in metres).

    Attributes:
        mode: ``precise`` or ``power``.
        reason: one sentence with the deciding figures.
        min_width: the object's smallest width.
        max_extent: the object's largest bounding-box side.
        aperture: the hand's largest thumb-index aperture.
        fits: ``min_width + clearance <= aperture``.
        small: ``max_extent <= small_extent``.
        thin: ``min_width <= thin_width``.
        thresholds: ``thin_width``, ``small_extent``, ``clearance`` used.
    """

    mode: str
    reason: str
    min_width: float
    max_extent: float
    aperture: float
    fits: bool
    small: bool
    thin: bool
    thresholds: dict

    def to_dict(self) -> dict:
        """JSON-friendly form."""
        return asdict(self)


def thumb_index_aperture(hand: Hand, samples: int = 41) -> float:
    """Largest distance [m] between the thumb's and the index's primary pads along the straight
    joint-space path from the ``pinch`` to the ``open`` posture (``samples`` points).
    """
    q_pinch, q_open = hand.posture("pinch"), hand.posture("open")
    best = 0.0
    for lam in np.linspace(0.0, 1.0, samples):
        q = q_pinch + lam * (q_open - q_pinch)
        p_t, _ = hand.pad_points_world(np.eye(4), q, "thumb", [0])
        p_i, _ = hand.pad_points_world(np.eye(4), q, "index", [0])
        best = max(best, float(np.linalg.norm(p_i[0] - p_t[0])))
    return best


def classify(
    obj: GraspObject,
    hand: Hand,
    thin_width: float = THIN_WIDTH,
    small_extent: float = SMALL_EXTENT,
    clearance: float = APERTURE_CLEARANCE,
) -> Classification:
    """Choose ``precise`` or ``power`` for ``obj`` grasped by ``hand`` (module docstring).

    Args:
        obj: the object.
        hand: the hand (its thumb-index aperture decides whether the object fits a pinch).
        thin_width: objects at most this wide are thin [m].
        small_extent: objects at most this long are small [m].
        clearance: aperture margin over the smallest width [m].
    """
    width = float(obj.min_width)
    extent = float(obj.max_extent)
    aperture = thumb_index_aperture(hand)
    fits = width + clearance <= aperture
    small = extent <= small_extent
    thin = width <= thin_width
    mm = 1e3
    if fits and (small or thin):
        why = "small" if small else "thin"
        what = (
            f"largest side {extent * mm:.1f} mm <= {small_extent * mm:.0f} mm"
            if small
            else f"smallest width {width * mm:.1f} mm <= {thin_width * mm:.0f} mm"
        )
        reason = (
            f"precise: {why} ({what}) and it fits the {hand.name} thumb-index aperture "
            f"({width * mm:.1f} + {clearance * mm:.0f} <= {aperture * mm:.0f} mm)"
        )
        mode = "precise"
    elif not fits:
        reason = (
            f"power: the smallest width {width * mm:.1f} mm (+ {clearance * mm:.0f} mm) exceeds the "
            f"{hand.name} thumb-index aperture {aperture * mm:.0f} mm"
        )
        mode = "power"
    else:
        reason = (
            f"power: neither small (largest side {extent * mm:.1f} mm > {small_extent * mm:.0f} mm) nor thin "
            f"(smallest width {width * mm:.1f} mm > {thin_width * mm:.0f} mm)"
        )
        mode = "power"
    return Classification(
        mode=mode,
        reason=reason,
        min_width=width,
        max_extent=extent,
        aperture=aperture,
        fits=fits,
        small=small,
        thin=thin,
        thresholds={"thin_width": thin_width, "small_extent": small_extent, "clearance": clearance},
    )


__all__: Sequence[str] = [
    "APERTURE_CLEARANCE",
    "SMALL_EXTENT",
    "THIN_WIDTH",
    "Classification",
    "classify",
    "thumb_index_aperture",
]
