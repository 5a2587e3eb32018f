"""Tests of p2popt.objects: built-ins with known dimensions, loading/validation, posing, queries."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import trimesh

from p2popt import tol
from p2popt.errors import BadInputError, MeshError
from p2popt.objects import (
    DECOMPOSITIONS,
    GraspObject,
    MeshWarning,
    builtin_names,
    load_object,
    make_builtin,
)

MM = 1e-3
REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples" / "objects"

# ISO 4032 M4 nut
NUT_AF = 7.0 * MM
NUT_H = 3.2 * MM
NUT_BORE_R = 0.5 * 4.1 * MM
NUT_AC = NUT_AF / math.cos(math.radians(30.0))


def rot_x(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def random_rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    pose = np.eye(4)
    pose[:3, :3] = q
    pose[:3, 3] = rng.uniform(-0.1, 0.1, 3)
    return pose


def transform(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return points @ matrix[:3, :3].T + matrix[:3, 3]


# ---------------------------------------------------------------------------------------------------
# Built-ins
# ---------------------------------------------------------------------------------------------------


def test_nut_dimensions():
    nut = make_builtin("m4-nut")
    assert nut.is_watertight and nut.is_winding_consistent
    # corners on x (across corners), flats across y, thickness along z
    np.testing.assert_allclose(nut.extents, [NUT_AC, NUT_AF, NUT_H], rtol=0, atol=1e-12)
    np.testing.assert_allclose(nut.bounds.mean(axis=0), 0.0, atol=1e-15)
    # width along each of the six flat normals (30 deg + k 60 deg) is the across-flats size
    for k in range(6):
        a = math.radians(30.0 + 60.0 * k)
        proj = nut.vertices @ np.array([math.cos(a), math.sin(a), 0.0])
        assert proj.max() - proj.min() == pytest.approx(NUT_AF, abs=1e-12)
    radii = np.linalg.norm(nut.vertices[:, :2], axis=1)
    bore = radii < 3.0 * MM
    assert bore.sum() == 96  # 48-gon, top and bottom
    np.testing.assert_allclose(radii[bore], NUT_BORE_R, atol=1e-12)
    np.testing.assert_allclose(radii[~bore], NUT_AC / 2, atol=1e-12)
    analytic = (2.0 * math.sqrt(3.0) * (NUT_AF / 2) ** 2 - math.pi * NUT_BORE_R**2) * NUT_H
    assert nut.volume == pytest.approx(analytic, rel=0.02)
    assert nut.volume > 0.0


EXPECTED_EXTENTS_MM = {
    "m4-nut": (NUT_AC / MM, 7.0, 3.2),
    "pen": (10.0, 10.0, 140.0),
    "aa-battery": (14.5, 14.5, 50.5),
    "toast": (100.0, 100.0, 12.0),
    "asparagus": (10.0, 10.0, 180.0),
    "sphere-30mm": (30.0, 30.0, 30.0),
    "sphere-12.5mm": (12.5, 12.5, 12.5),
    "box-20x30x40mm": (20.0, 30.0, 40.0),
    "box-1.5x2x3.25mm": (1.5, 2.0, 3.25),
    "cube-25mm": (25.0, 25.0, 25.0),
    "cylinder-8x40mm": (8.0, 8.0, 40.0),
    "cylinder-12.5x80.5mm": (12.5, 12.5, 80.5),
}


@pytest.mark.parametrize("name", sorted(EXPECTED_EXTENTS_MM))
def test_builtin_extents(name):
    mesh = make_builtin(name)
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.extents, np.array(EXPECTED_EXTENTS_MM[name]) * MM, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-12)  # centred at the origin
    # loading is the same mesh, in metres, with extents unchanged
    np.testing.assert_allclose(load_object(name).extent, mesh.extents, atol=1e-12)


def test_builtin_volumes():
    assert make_builtin("toast").volume == pytest.approx(0.1 * 0.1 * 0.012, rel=1e-12)
    assert make_builtin("pen").volume == pytest.approx(math.pi * 0.005**2 * 0.14, rel=2e-3)
    assert make_builtin("aa-battery").volume == pytest.approx(math.pi * 0.00725**2 * 0.0505, rel=2e-3)
    assert make_builtin("sphere-30mm").volume == pytest.approx(4 / 3 * math.pi * 0.015**3, rel=1e-2)
    capsule = math.pi * 0.005**2 * (0.18 - 0.005) + 2 / 3 * math.pi * 0.005**3
    assert make_builtin("asparagus").volume == pytest.approx(capsule, rel=5e-3)


def test_builtin_names_listed():
    names = builtin_names()
    for name in ["m4-nut", "pen", "aa-battery", "toast", "asparagus"]:
        assert name in names
    for pattern in ["sphere-<D>mm", "box-<X>x<Y>x<Z>mm", "cube-<S>mm", "cylinder-<D>x<L>mm"]:
        assert pattern in names


@pytest.mark.parametrize("name", ["spere-30mm", "sphere-30", "box-1x2mm", "nut", ""])
def test_unknown_builtin_lists_builtins(name):
    with pytest.raises(MeshError) as info:
        make_builtin(name)
    assert "m4-nut" in str(info.value) and "sphere-<D>mm" in str(info.value)


def test_zero_dimension_builtin():
    with pytest.raises(MeshError, match="positive"):
        make_builtin("sphere-0mm")


# ---------------------------------------------------------------------------------------------------
# Half-spaces, widths
# ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "rows"), [("toast", 6), ("cube-10mm", 6), ("box-20x30x40mm", 6), ("m4-nut", 8), ("pen", 66)]
)
@pytest.mark.parametrize("posed", [False, True])
def test_planes_rows_and_containment(name, rows, posed):
    obj = load_object(name, pose=random_rigid(3) if posed else None)
    planes = obj.planes()
    assert len(planes) == len(obj.pieces) == 1
    a, b = planes[0]
    assert a.shape == (rows, 3) and b.shape == (rows,)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-12)
    assert np.all(obj.mesh.vertices @ a.T <= b + 1e-9)
    # every plane is supporting: some vertex touches it
    assert np.all(np.min(np.abs(obj.mesh.vertices @ a.T - b), axis=0) < 1e-9)
    # outward: the centroid is strictly inside
    assert np.all(a @ obj.centroid < b)


def test_nut_planes_values():
    a, b = load_object("m4-nut").planes()[0]
    caps = np.abs(a[:, 2]) > 0.5
    assert caps.sum() == 2
    np.testing.assert_allclose(b[caps], NUT_H / 2, atol=1e-12)
    np.testing.assert_allclose(b[~caps], NUT_AF / 2, atol=1e-12)
    angles = np.sort(np.degrees(np.arctan2(a[~caps, 1], a[~caps, 0])) % 360.0)
    np.testing.assert_allclose(angles, [30, 90, 150, 210, 270, 330], atol=1e-9)


def test_planes_returns_copies():
    obj = load_object("cube-10mm")
    a, b = obj.planes()[0]
    b[:] = 0.0
    assert np.all(obj.planes()[0][1] > 0.0)


@pytest.mark.slow
def test_min_width():
    assert load_object("m4-nut").min_width == pytest.approx(NUT_H, abs=1e-12)
    assert load_object("m4-nut", pose=random_rigid(1)).min_width == pytest.approx(NUT_H, abs=1e-12)
    assert load_object("toast").min_width == pytest.approx(0.012, abs=1e-12)
    # a 64-gon's flat-to-flat width
    assert load_object("pen").min_width == pytest.approx(0.01 * math.cos(math.pi / 64), abs=1e-12)


# ---------------------------------------------------------------------------------------------------
# Posing
# ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_free_pose_centres_hull_centroid():
    # the asparagus is not symmetric along z: its hull centroid is not its bounding-box centre
    source = make_builtin("asparagus")
    obj = load_object("asparagus")
    com = source.convex_hull.center_mass
    assert abs(com[2]) > 1e-4
    np.testing.assert_allclose(obj.centroid, 0.0, atol=1e-12)
    np.testing.assert_allclose(obj.mesh.convex_hull.center_mass, 0.0, atol=1e-12)
    np.testing.assert_allclose(obj.world_T_source[:3, 3], -com, atol=1e-15)
    np.testing.assert_allclose(obj.world_T_source[:3, :3], np.eye(3), atol=0)
    assert not obj.on_table and obj.scale == 1.0 and obj.source == "builtin:asparagus"


def test_pose_applied_after_centring():
    pose = np.eye(4)
    pose[:3, :3] = rot_x(math.pi / 2)
    pose[:3, 3] = [0.1, -0.2, 0.3]
    obj = load_object("m4-nut", pose=pose)
    np.testing.assert_allclose(obj.centroid, [0.1, -0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(obj.extent, [NUT_AC, NUT_H, NUT_AF], atol=1e-12)  # y <-> z
    np.testing.assert_allclose(
        obj.mesh.vertices, transform(make_builtin("m4-nut").vertices, obj.world_T_source), atol=1e-15
    )
    np.testing.assert_allclose(obj.pieces[0].bounds, obj.bounds, atol=1e-15)
    with pytest.raises(ValueError):
        obj.world_T_source[0, 0] = 2.0  # read-only


@pytest.mark.slow
def test_table_nut_lies_flat():
    obj = load_object("m4-nut", table=True)
    assert obj.on_table
    assert obj.extent[2] == pytest.approx(NUT_H, abs=1e-12)
    assert obj.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(obj.centroid[:2], 0.0, atol=1e-12)
    assert obj.min_width == pytest.approx(NUT_H, abs=1e-12)
    assert obj.pieces[0].bounds[0, 2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "diameter", "length"),
    [("pen", 0.01, 0.14), ("aa-battery", 0.0145, 0.0505), ("asparagus", 0.01, 0.18)],
)
def test_table_long_objects_lie_on_their_side(name, diameter, length):
    # each of the 64 side facets alone is less probable than a battery's end cap: the side
    # facets (same centre-of-mass height) must be pooled for the battery to lie down
    obj = load_object(name, table=True)
    assert obj.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert obj.extent[2] == pytest.approx(diameter * math.cos(math.pi / 64), abs=1e-9)  # on a flat
    assert np.max(obj.extent[:2]) == pytest.approx(length, abs=1e-9)
    np.testing.assert_allclose(obj.centroid[:2], 0.0, atol=1e-12)


@pytest.mark.parametrize(("name", "height"), [("box-10x20x30mm", 0.01), ("cylinder-40x10mm", 0.01)])
def test_table_flat_objects_lie_on_their_largest_face(name, height):
    obj = load_object(name, table=True)
    assert obj.extent[2] == pytest.approx(height, abs=1e-12)
    assert obj.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)


def test_table_with_pose_drops_to_table():
    pose = np.eye(4)
    pose[:3, :3] = rot_x(math.pi / 2)  # nut standing on a flat
    pose[:3, 3] = [0.05, 0.02, 0.5]
    obj = load_object("m4-nut", table=True, pose=pose)
    assert obj.bounds[0, 2] == pytest.approx(0.0, abs=1e-12)
    assert obj.extent[2] == pytest.approx(NUT_AF, abs=1e-12)
    np.testing.assert_allclose(obj.centroid[:2], [0.05, 0.02], atol=1e-12)


def test_bad_pose():
    with pytest.raises(BadInputError, match="4, 4"):
        load_object("m4-nut", pose=np.eye(3))
    scaled = np.eye(4)
    scaled[0, 0] = 2.0
    with pytest.raises(BadInputError, match="rigid"):
        load_object("m4-nut", pose=scaled)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    with pytest.raises(BadInputError, match="rigid"):
        load_object("m4-nut", pose=mirror)
    nan = np.eye(4)
    nan[0, 3] = np.nan
    with pytest.raises(BadInputError):
        load_object("m4-nut", pose=nan)


# ---------------------------------------------------------------------------------------------------
# Surface queries
# ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_closest_sphere_against_analytic():
    radius = 0.015
    obj = load_object("sphere-30mm")
    rng = np.random.default_rng(7)
    dirs = rng.normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    r = rng.uniform(0.002, 0.04, 300)
    closest, signed, normals = obj.closest(dirs * r[:, None])
    assert closest.shape == (300, 3) and signed.shape == (300,) and normals.shape == (300, 3)
    # icosphere (3 subdivisions) faces sag at most ~0.07 mm inside a 15 mm sphere
    assert np.max(np.abs(signed - (r - radius))) < 0.1 * MM
    assert np.max(np.abs(np.linalg.norm(closest, axis=1) - radius)) < 0.1 * MM
    far = np.abs(r - radius) > 0.2 * MM
    assert far.sum() > 250
    np.testing.assert_array_equal(np.sign(signed[far]), np.sign(r[far] - radius))
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    assert np.min(np.einsum("ij,ij->i", normals, dirs)) > 0.99  # outward, close to radial


def test_closest_nut_bore_and_material():
    obj = load_object("m4-nut")
    points = np.array([[0.0, 0.0, 0.0], [0.0, 3.0 * MM, 0.0], [0.0, 0.0, 5.0 * MM]])
    closest, signed, normals = obj.closest(points)
    # centre of the bore: outside, nearest bore-polygon edge midpoint
    assert signed[0] == pytest.approx(NUT_BORE_R * math.cos(math.pi / 48), abs=1e-12)
    # in the material 0.5 mm under the flat at +y
    assert signed[1] == pytest.approx(-0.5 * MM, abs=1e-12)
    np.testing.assert_allclose(normals[1], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(closest[1], [0.0, NUT_AF / 2, 0.0], atol=1e-12)
    # above the top cap
    assert signed[2] > 0.0


def test_closest_rejects_bad_points():
    obj = load_object("cube-10mm")
    with pytest.raises(BadInputError):
        obj.closest(np.zeros((4, 2)))
    with pytest.raises(BadInputError):
        obj.closest(np.array([[np.nan, 0.0, 0.0]]))


@pytest.mark.slow
def test_surface_points_deterministic_and_on_surface():
    obj = load_object("m4-nut", pose=random_rigid(5))
    p1, n1 = obj.surface_points(500, seed=3)
    p2, n2 = obj.surface_points(500, seed=3)
    p3, _ = obj.surface_points(500, seed=4)
    assert p1.shape == (500, 3) and n1.shape == (500, 3)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(n1, n2)
    assert not np.allclose(p1, p3)
    _, signed, _ = obj.closest(p1)
    assert np.max(np.abs(signed)) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(n1, axis=1), 1.0, atol=1e-12)
    # outward: a small step along the normal leaves the object
    _, out, _ = obj.closest(p1 + 1e-5 * n1)
    assert np.all(out > 0.0)
    with pytest.raises(BadInputError):
        obj.surface_points(0, seed=0)


# ---------------------------------------------------------------------------------------------------
# Files: example files, formats, determinism
# ---------------------------------------------------------------------------------------------------


def test_example_nut_files_match_builtin():
    nut = make_builtin("m4-nut")
    m = trimesh.load_mesh(EXAMPLES / "nut.obj", process=False)
    np.testing.assert_allclose(m.vertices, nut.vertices, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(m.faces, nut.faces)
    mm = trimesh.load_mesh(EXAMPLES / "nut_mm.obj", process=False)
    np.testing.assert_allclose(mm.vertices * MM, nut.vertices, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(mm.faces, nut.faces)


def test_load_example_file():
    obj = load_object(EXAMPLES / "nut.obj")
    assert isinstance(obj, GraspObject)
    assert obj.name == "nut" and obj.source == str((EXAMPLES / "nut.obj").resolve())
    assert obj.watertight
    np.testing.assert_allclose(obj.extent, [NUT_AC, NUT_AF, NUT_H], atol=1e-12)
    assert obj.min_width == pytest.approx(NUT_H, abs=1e-12)


def test_mm_nut_needs_scale():
    with pytest.raises(MeshError) as info:
        load_object(EXAMPLES / "nut_mm.obj")
    assert "--scale 0.001" in str(info.value) and "8.08 m across" in str(info.value)
    obj = load_object(EXAMPLES / "nut_mm.obj", scale=0.001)
    assert obj.scale == 0.001
    np.testing.assert_allclose(obj.extent, [NUT_AC, NUT_AF, NUT_H], atol=1e-12)
    assert obj.mesh.volume == pytest.approx(make_builtin("m4-nut").volume, rel=1e-9)


@pytest.mark.parametrize("scale", [1e-6, 1.0])  # nut_mm.obj becomes 8 um or stays 8 m
def test_scaled_size_still_checked(scale):
    with pytest.raises(MeshError, match="after --scale"):
        load_object(EXAMPLES / "nut_mm.obj", scale=scale)


@pytest.mark.parametrize("scale", [-0.001, 0.0, float("nan"), float("inf"), "0.001", True])
def test_bad_scale(scale):
    with pytest.raises(BadInputError, match="scale"):
        load_object(EXAMPLES / "nut_mm.obj", scale=scale)


def test_scale_applies_to_builtins():
    np.testing.assert_allclose(load_object("cube-10mm", scale=2.0).extent, 0.02, atol=1e-12)


@pytest.mark.slow
def test_same_file_twice_identical():
    path = EXAMPLES / "nut.obj"
    for kwargs in ({}, {"table": True}, {"pose": random_rigid(9)}):
        a, b = load_object(path, **kwargs), load_object(path, **kwargs)
        np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
        np.testing.assert_array_equal(a.mesh.faces, b.mesh.faces)
        np.testing.assert_array_equal(a.world_T_source, b.world_T_source)
        np.testing.assert_array_equal(a.pieces[0].vertices, b.pieces[0].vertices)
        for (a1, b1), (a2, b2) in zip(a.planes(), b.planes(), strict=True):
            np.testing.assert_array_equal(a1, a2)
            np.testing.assert_array_equal(b1, b2)


def test_stl_is_merged_watertight(tmp_path):
    path = tmp_path / "nut.stl"
    make_builtin("m4-nut").export(path)
    obj = load_object(path)
    assert obj.watertight
    assert len(obj.mesh.vertices) == 108
    assert obj.mesh.volume == pytest.approx(make_builtin("m4-nut").volume, rel=1e-6)


def test_glb_scene_is_concatenated(tmp_path):
    a = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    b = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    b.apply_translation((0.03, 0.0, 0.0))
    path = tmp_path / "two.glb"
    trimesh.Scene([a, b]).export(path)
    obj = load_object(path)
    assert obj.mesh.body_count == 2
    assert obj.mesh.volume == pytest.approx(2e-6, rel=1e-6)
    np.testing.assert_allclose(obj.extent, [0.04, 0.01, 0.01], atol=1e-7)  # glb stores float32


@pytest.mark.slow
def test_inverted_mesh_is_fixed(tmp_path):
    mesh = make_builtin("cube-10mm")
    mesh.invert()
    path = tmp_path / "inverted.obj"
    mesh.export(path)
    obj = load_object(path)
    assert obj.mesh.volume > 0.0
    _, signed, _ = obj.closest(np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]]))
    np.testing.assert_allclose(signed, [-0.005, 0.015], atol=1e-12)


# ---------------------------------------------------------------------------------------------------
# Bad files and names
# ---------------------------------------------------------------------------------------------------


def test_missing_file_names_file_and_builtins(tmp_path):
    path = tmp_path / "no_such_mesh.obj"
    with pytest.raises(MeshError) as info:
        load_object(path)
    message = str(info.value)
    assert "no_such_mesh.obj" in message and "does not exist" in message
    assert "m4-nut" in message and "cylinder-<D>x<L>mm" in message


def test_unknown_name_names_it_and_lists_builtins():
    with pytest.raises(MeshError) as info:
        load_object("m5-nut")
    assert "m5-nut" in str(info.value) and "m4-nut" in str(info.value) and "sphere-<D>mm" in str(info.value)


def test_directory_is_not_a_mesh(tmp_path):
    with pytest.raises(MeshError, match="directory"):
        load_object(tmp_path)


def test_empty_file(tmp_path):
    path = tmp_path / "empty.obj"
    path.write_bytes(b"")
    with pytest.raises(MeshError, match="empty"):
        load_object(path)


@pytest.mark.parametrize(
    ("filename", "content"),
    [
        ("garbage.obj", b"hello world\nthis is not a mesh\n"),
        ("garbage.stl", b"solid x\nnot really\n"),
        ("garbage.glb", b"\x00\x01\x02garbage bytes"),
        ("garbage.ply", b"ply\nformat nonsense\n"),
        ("blank.off", b"   \n\n"),
    ],
)
def test_garbage_file(tmp_path, filename, content):
    path = tmp_path / filename
    path.write_bytes(content)
    with pytest.raises(MeshError) as info:
        load_object(path)
    assert filename in str(info.value)
    assert ".obj" in str(info.value)  # says which formats are supported


def test_unsupported_extension(tmp_path):
    path = tmp_path / "mesh.txt"
    path.write_text("v 0 0 0\n")
    with pytest.raises(MeshError, match="unsupported extension"):
        load_object(path)


def test_vertices_only_is_point_cloud(tmp_path):
    path = tmp_path / "cloud.obj"
    path.write_text("v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv 0 0 0.01\n")
    with pytest.raises(MeshError, match="no faces"):
        load_object(path)


def test_nan_vertex(tmp_path):
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 0.01 0 0\nv 0 0.01 0\nv nan 0 0.01\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    with pytest.raises(MeshError, match="1 of 4 vertices are not finite"):
        load_object(path)


def test_flat_mesh(tmp_path):
    path = tmp_path / "square.obj"
    path.write_text("v 0 0 0\nv 0.01 0 0\nv 0.01 0.01 0\nv 0 0.01 0\nf 1 2 3\nf 1 3 4\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeshWarning)
        with pytest.raises(MeshError, match="flat"):
            load_object(path)


@pytest.mark.slow
def test_non_watertight_warns(tmp_path):
    box = make_builtin("cube-10mm")
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    path = tmp_path / "open_box.obj"
    open_box.export(path)
    with pytest.warns(MeshWarning, match="not watertight"):
        obj = load_object(path)
    assert not obj.watertight
    _, signed, _ = obj.closest(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.02]]))
    np.testing.assert_allclose(signed, [-0.005, 0.015], atol=1e-12)
    # watertight inputs do not warn
    with warnings.catch_warnings():
        warnings.simplefilter("error", MeshWarning)
        load_object("cube-10mm")


def test_unknown_decomposition():
    with pytest.raises(BadInputError) as info:
        load_object("m4-nut", decomposition="vhacd")
    for valid in DECOMPOSITIONS:
        assert valid in str(info.value)


def test_max_extent_constant_used():
    obj = load_object("cube-10mm", scale=tol.MAX_OBJECT_EXTENT / 0.01)  # exactly 1 m: allowed
    assert obj.max_extent == pytest.approx(tol.MAX_OBJECT_EXTENT)
    with pytest.raises(MeshError):
        load_object("cube-10mm", scale=1.01 * tol.MAX_OBJECT_EXTENT / 0.01)


# ---------------------------------------------------------------------------------------------------
# CoACD (one small mesh; ~0.5 s)
# ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_coacd_l_shape(tmp_path):
    pytest.importorskip("coacd")
    bar = trimesh.creation.box(extents=(0.04, 0.01, 0.01))
    post = trimesh.creation.box(extents=(0.01, 0.01, 0.04))
    post.apply_translation((0.015, 0.0, 0.015))
    shape = trimesh.boolean.union([bar, post], engine="manifold")
    path = tmp_path / "ell.obj"
    shape.export(path)
    obj = load_object(path, decomposition="coacd", pose=random_rigid(2))
    assert len(obj.pieces) >= 2
    hull_volume = obj.mesh.convex_hull.volume
    assert sum(p.volume for p in obj.pieces) < 0.9 * hull_volume  # tighter than the hull
    assert sum(p.volume for p in obj.pieces) == pytest.approx(obj.mesh.volume, rel=0.1)
    for piece, (a, b) in zip(obj.pieces, obj.planes(), strict=True):
        assert piece.is_convex
        assert np.all(piece.vertices @ a.T <= b + 1e-9)
    # every surface sample of the object lies in some piece (pieces cover the mesh, to 0.5 mm)
    points, _ = obj.surface_points(200, seed=0)
    slack = np.stack([np.max(points @ a.T - b, axis=1) for a, b in obj.planes()])
    assert np.all(slack.min(axis=0) < 0.5 * MM)
    # cached: a second load (other pose) gives the same pieces in its own frame
    again = load_object(path, decomposition="coacd")
    assert len(again.pieces) == len(obj.pieces)
    back = np.linalg.inv(obj.world_T_source)
    for p1, p2 in zip(obj.pieces, again.pieces, strict=True):
        np.testing.assert_allclose(
            transform(np.asarray(p1.vertices), again.world_T_source @ back), p2.vertices, atol=1e-12
        )


@pytest.mark.slow
def test_object_record_reloads_in_the_solved_pose(tmp_path):
    from p2popt.objects import load_object_record, object_record

    obj = load_object("m4-nut", table=True)
    rec = object_record(obj)
    again, stored = load_object_record(rec)
    assert np.allclose(again.world_T_source, stored, atol=1e-12) and again.on_table
    assert np.allclose(again.mesh.vertices, obj.mesh.vertices)
    moved = dict(rec, world_T_source=np.asarray(rec["world_T_source"]).tolist())
    moved["world_T_source"][0][3] += 0.01  # as if the file had changed since the solve
    _, stored = load_object_record(moved)
    assert not np.allclose(again.world_T_source, stored, atol=1e-7)
    with pytest.raises(BadInputError, match="malformed"):
        load_object_record({"source": "builtin:m4-nut"})
    with pytest.raises(BadInputError, match="cannot reload the result's object"):
        load_object_record(dict(rec, source=str(tmp_path / "gone.obj")))


def _winding_inside(mesh: trimesh.Trimesh, p: np.ndarray) -> bool:
    """Inside test by the generalised winding number (exact for a closed mesh; independent of trimesh)."""
    a = mesh.triangles - p
    A, B, C = a[:, 0], a[:, 1], a[:, 2]
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (A, B, C))
    det = np.einsum("ij,ij->i", A, np.cross(B, C))
    den = la * lb * lc + np.einsum("ij,ij->i", A, B) * lc + np.einsum("ij,ij->i", B, C) * la
    den = den + np.einsum("ij,ij->i", C, A) * lb
    return bool(np.sum(2.0 * np.arctan2(det, den)) / (4.0 * np.pi) > 0.5)


def _segment_closest(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest points ``(k, F, 3)`` of points ``(k, 1, 3)`` on segments ``a b`` ``(F, 3)`` (clamped projection)."""
    ab = b - a
    t = np.clip(np.einsum("kfi,fi->kf", p - a, ab) / np.einsum("fi,fi->f", ab, ab), 0.0, 1.0)
    return a + t[..., None] * ab


def _face_distances(triangles: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distances ``(k, F)`` [m] of points to every triangle, an independent construction: the distance to
    the face's plane when the point lies over the face (inside its three edges' in-plane half-planes),
    else the nearest of the three clamped edge projections."""
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = pts[:, None, :]
    over = np.ones((len(pts), len(triangles)), dtype=bool)
    edge = np.full(over.shape, np.inf)
    for y, z in ((a, b), (b, c), (c, a)):
        over &= np.einsum("kfi,fi->kf", p - y, np.cross(n, z - y)) >= 0.0
        edge = np.minimum(edge, np.linalg.norm(p - _segment_closest(p, y, z), axis=2))
    return np.where(over, np.abs(np.einsum("kfi,fi->kf", p - a, n)), edge)


def _query_points(obj: GraspObject, seed: int, n: int) -> np.ndarray:
    """``9 n`` points near, on and inside the surface, next to and on vertices and edges, and far away."""
    rng = np.random.default_rng(seed)
    m = obj.mesh
    surface, _ = trimesh.sample.sample_surface(m, 2 * n, seed=seed)
    corners = m.vertices[rng.integers(len(m.vertices), size=n)]
    e = m.vertices[m.edges_unique[rng.integers(len(m.edges_unique), size=n)]]
    t = rng.uniform(size=(n, 1))
    edges = t * e[:, 0] + (1.0 - t) * e[:, 1]
    size = obj.max_extent
    return np.vstack([
        surface, corners, edges,
        surface + rng.normal(scale=1e-3, size=surface.shape),
        surface + rng.normal(scale=1e-5, size=surface.shape),
        corners + rng.normal(scale=3e-4, size=corners.shape),
        edges + rng.normal(scale=3e-4, size=edges.shape),
        rng.uniform(m.bounds[0], m.bounds[1], (n, 3)),  # inside and out, across the box
        rng.normal(scale=2.0 * size, size=(n // 3, 3)),  # far away
    ])


@pytest.mark.parametrize(
    "name",
    ["m4-nut", "pen", "aa-battery", "toast", "asparagus", "sphere-30mm", "cube-40mm", "box-30x20x10mm",
     "cylinder-30x80mm", "nut-10x5x6mm", "large-sphere"],
)
def test_closest_points_are_the_nearest_surface_points(name, tmp_path):
    """``closest`` on every built-in (and a 5120-face sphere, which takes the culled path), at points near,
    on, inside and far from the surface, next to and on edges and vertices:

    * the distance is the smallest distance to any face (an independent per-face construction), and the
      point lies on the face reported, at that distance, with the barycentric coordinates returned;
    * against ``trimesh.proximity.closest_point``: never farther; the same distance where trimesh's own tie
      rule does not apply (it swaps to the second-nearest face when the two squared distances differ by
      less than 1e-8 m^2, i.e. up to tens of um apart at 0.1 mm, if that face faces the point better); the
      same point and face where the nearest face is unique (runner-up 1e-9 m farther);
    * the normals are the interpolated normals of the face reported; the sign is the winding number's and
      trimesh's ray test's for points more than 1 um off the surface.
    """
    from p2popt.objects import closest_on_triangles

    if name == "large-sphere":
        path = tmp_path / "sphere.obj"
        trimesh.creation.icosphere(subdivisions=4, radius=0.02).export(path)
        obj = load_object(path)
        assert len(obj.mesh.faces) > 4096
    else:
        obj = load_object(name)
    pts = _query_points(obj, seed=len(name), n=12 if len(obj.mesh.faces) > 1000 else 30)
    close, signed, normals = obj.closest(pts)
    query = obj._smooth_query
    own, dist, face, bary = closest_on_triangles(query, pts)
    assert np.array_equal(own, close) and np.array_equal(dist, np.abs(signed))
    per_face = _face_distances(query.triangles, pts)
    order = np.sort(per_face, axis=1)
    np.testing.assert_allclose(dist, order[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts - close, axis=1), dist, rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", bary, query.triangles[face]), close, rtol=0, atol=1e-15)
    assert np.all(bary >= -1e-12) and np.allclose(bary.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(per_face[np.arange(len(pts)), face], dist, rtol=0, atol=1e-12)

    ref_close, ref_dist, ref_face = trimesh.proximity.closest_point(obj._smooth_mesh, pts)
    assert np.all(dist <= ref_dist + 1e-12)
    sq = order[:, :2] ** 2
    trimesh_rule = (sq[:, 1] - sq[:, 0] < trimesh.tol.merge) & (sq[:, 0] > trimesh.tol.merge)
    assert (~trimesh_rule).sum() > len(pts) / 2
    np.testing.assert_allclose(dist[~trimesh_rule], ref_dist[~trimesh_rule], rtol=0, atol=1e-12)
    unique = ~trimesh_rule & (order[:, 1] - order[:, 0] > 1e-9)
    assert unique.sum() > len(pts) / 3
    np.testing.assert_array_equal(face[unique], ref_face[unique])
    np.testing.assert_allclose(close[unique], ref_close[unique], rtol=0, atol=1e-12)

    np.testing.assert_allclose(normals, obj.surface_normals(close, face), rtol=0, atol=1e-9)
    far = np.abs(signed) > 1e-6
    assert far.sum() > len(pts) / 3
    inside = signed < 0
    assert 0 < inside[far].sum() < far.sum()
    assert np.array_equal(inside[far], obj.mesh.contains(pts[far]))
    assert all(inside[k] == _winding_inside(obj.mesh, pts[k]) for k in np.nonzero(far)[0][::4])


def test_closest_at_a_shared_edge_or_vertex_reports_the_face_the_point_is_in_front_of():
    """Off a cube's edge or corner every face through it is equally near; the face reported is the one
    whose outward normal is closest to the direction from the surface point to the query, so the
    normal is that face's."""
    obj = load_object("cube-20mm")
    h = 0.01
    pts = np.array([
        [h + 3e-4, h + 1e-4, 0.0],  # off the +x/+y edge, more along +x
        [h + 1e-4, h + 3e-4, 0.0],  # ... more along +y
        [h + 1e-4, h + 2e-4, h + 5e-4],  # off the corner, most along +z
        [h + 5e-4, -h - 1e-4, -h - 2e-4],  # off the corner, most along +x
    ])
    close, signed, normals = obj.closest(pts)
    np.testing.assert_allclose(close, [[h, h, 0.0], [h, h, 0.0], [h, h, h], [h, -h, -h]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(signed, np.linalg.norm(pts - close, axis=1), rtol=0, atol=1e-15)
    np.testing.assert_allclose(normals, np.eye(3)[[0, 1, 2, 0]], rtol=0, atol=1e-12)


def test_a_pickled_object_answers_like_the_original():
    """An object pickled after its queries ran (a dask worker receives such copies) gives the same inside
    test and closest points: its cached r-trees are not pickled, they are made again."""
    import pickle

    obj = load_object("m4-nut")
    pts = np.random.default_rng(0).uniform(-5e-3, 5e-3, (200, 3))
    inside, (close, signed, normals) = obj.mesh.contains(pts), obj.closest(pts)
    assert 0 < inside.sum() < len(pts)
    back = pickle.loads(pickle.dumps(obj))
    assert np.array_equal(back.mesh.contains(pts), inside)
    for a, b in zip(back.closest(pts), (close, signed, normals), strict=True):
        assert np.array_equal(a, b)
    assert back.name == obj.name and np.array_equal(back.world_T_source, obj.world_T_source)


def test_winding_inside_is_exact_on_a_box_and_agrees_with_the_ray_test_off_the_surface():
    """The winding-number inside test: a 20 mm box's inside is ``|x|, |y|, |z| < 10 mm`` (points more
    than 1 um from a face), and on the nut it answers what trimesh's ray test answers for points off the
    surface, whichever way the faces are wound."""
    from p2popt.objects import winding_inside

    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    rng = np.random.default_rng(5)
    pts = rng.uniform(-0.015, 0.015, (400, 3))
    margin = np.abs(np.abs(pts) - 0.01).min(axis=1)
    pts = pts[margin > 1e-6]
    truth = np.all(np.abs(pts) < 0.01, axis=1)
    assert 50 < truth.sum() < len(pts) - 50
    assert np.array_equal(winding_inside(box.triangles, pts), truth)
    assert np.array_equal(winding_inside(box.triangles[:, ::-1], pts), truth)  # inward-wound faces
    nut = load_object("m4-nut")
    q = rng.uniform(nut.mesh.bounds[0] - 1e-3, nut.mesh.bounds[1] + 1e-3, (300, 3))
    _, d, _ = trimesh.proximity.closest_point(nut.mesh, q)
    q = q[d > 1e-5]
    assert np.array_equal(winding_inside(nut.mesh.triangles, q, chunk=1000), nut.mesh.contains(q))


def test_the_sign_at_vertices_and_edges_is_the_same_in_every_run():
    """Points at the mesh's vertices and edge midpoints (and 1e-9 m off them) take the inside test that
    draws no random ray: fresh objects give the same signed distances, and the sign is the winding
    number's."""
    from p2popt.objects import winding_inside

    signs = []
    for _ in range(2):
        obj = load_object("m4-nut")
        m = obj.mesh
        rng = np.random.default_rng(8)
        edges = m.vertices[m.edges_unique[rng.integers(len(m.edges_unique), size=60)]].mean(axis=1)
        pts = np.vstack([m.vertices[rng.integers(len(m.vertices), size=60)], edges])
        pts = np.vstack([pts, pts + rng.normal(scale=1e-9, size=pts.shape)])
        _, signed, _ = obj.closest(pts)
        signs.append(signed)
    assert np.array_equal(signs[0], signs[1])
    off = np.abs(signs[0]) > 0  # exactly on the surface the distance is 0 whatever the sign
    assert np.array_equal((signs[0] < 0)[off], winding_inside(m.triangles, pts)[off])
