"""A result's JSON form: one pass over its dataclasses, the same document as ``dataclasses.asdict``."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from p2popt.results import FORMAT, SolveResult, _jsonable

DATA = Path(__file__).resolve().parent / "data"


def test_to_dict_is_asdict_made_jsonable_for_results_with_trajectories_squeezes_and_arm_motions():
    """SolveResult.to_dict (dataclasses walked by _jsonable) gives the document asdict + _jsonable gave, key
    order included, for stored results with contacts, trajectories, squeezes and arm records, also with NumPy
    scalars, a non-finite float and a tuple put into a grasp's record."""
    for name in ("xhand_nut_result.json", "xarm7_cube_result.json", "xarm7_nut_covers_result.json"):
        result = SolveResult.load(DATA / name)
        g = result.grasps[0]
        odd = replace(g, solve_time=np.float64(math.inf), start=np.int64(g.start), q=np.asarray(g.q),
                      validation={1: np.bool_(True), "path": DATA})
        for r in (result, replace(result, grasps=(odd, *result.grasps[1:]))):
            before = _jsonable({"format": FORMAT, **asdict(r)})
            assert json.dumps(r.to_dict(), indent=1) == json.dumps(before, indent=1)
