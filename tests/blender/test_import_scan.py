"""hoi.import_scan: a scanned PLY/OBJ mesh in metres, in the object frame; bad files change nothing."""

import struct

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.blender

VERTICES = np.array([[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.03, 0.0], [0.0, 0.0, 0.09],
                     [0.04, 0.03, 0.09]])
TRIANGLES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 4]])


def ply_binary(path, vertices=VERTICES, faces=TRIANGLES, colors=None, double=False):
    """A binary little-endian PLY as core.scanning writes it (vertices, optional colors, faces)."""
    kind = "double" if double else "float"
    header = ["ply", "format binary_little_endian 1.0", "comment test scan",
              f"element vertex {len(vertices)}",
              f"property {kind} x", f"property {kind} y", f"property {kind} z"]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    body = b""
    for i, v in enumerate(vertices):
        body += struct.pack("<3d" if double else "<3f", *v)
        if colors is not None:
            body += struct.pack("<3B", *colors[i])
    for f in faces:
        body += struct.pack("<B", len(f)) + struct.pack(f"<{len(f)}i", *f)
    path.write_bytes(("\n".join(header) + "\n").encode("ascii") + body)
    return path


def fingerprint():
    data = bpy.data
    return {kind: sorted(b.name for b in getattr(data, kind))
            for kind in ("objects", "collections", "meshes", "materials")} | {
        "active": getattr(bpy.context.view_layer.objects.active, "name", None),
        "selected": sorted(o.name for o in bpy.context.view_layer.objects if o.select_get())}


def mesh_arrays(obj):
    co = np.empty(3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    tris = np.empty(3 * len(obj.data.polygons), dtype=np.int32)
    assert all(len(p.vertices) == 3 for p in obj.data.polygons)
    obj.data.polygons.foreach_get("vertices", tris)
    return co.reshape(-1, 3), tris.reshape(-1, 3)


@pytest.mark.parametrize("double", [False, True])
def test_binary_ply_in_metres_and_the_object_frame(fresh_file, tmp_path, double):
    path = ply_binary(tmp_path / "cup_scan.ply", double=double)
    assert bpy.ops.hoi.import_scan(filepath=str(path)) == {'FINISHED'}
    obj = fresh_file.view_layer.objects.active
    assert obj.name == "cup_scan" and obj.type == 'MESH'
    np.testing.assert_allclose(np.array(obj.matrix_world), np.eye(4))  # the object frame
    co, tris = mesh_arrays(obj)
    np.testing.assert_allclose(co, VERTICES, atol=1e-7)  # metres, no axis conversion
    np.testing.assert_array_equal(tris, TRIANGLES)
    assert obj.dimensions.z == pytest.approx(0.09, abs=1e-7)


def test_ply_colors_quads_and_the_trimesh_writer(fresh_file, tmp_path):
    trimesh = pytest.importorskip("trimesh")
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30], [200, 100, 50]])
    quad = ply_binary(tmp_path / "quad.ply", faces=[[0, 1, 4, 2]], colors=colors)
    assert bpy.ops.hoi.import_scan(filepath=str(quad)) == {'FINISHED'}
    obj = fresh_file.view_layer.objects.active
    _co, tris = mesh_arrays(obj)
    np.testing.assert_array_equal(tris, [[0, 1, 4], [0, 4, 2]])  # a fan
    rgba = np.empty(4 * len(VERTICES), dtype=np.float32)
    obj.data.color_attributes["Color"].data.foreach_get("color_srgb", rgba)
    np.testing.assert_allclose(rgba.reshape(-1, 4)[:, :3], colors / 255.0, atol=1 / 255)
    # the PLY that core.scanning's writer (trimesh) produces
    path = tmp_path / "by_trimesh.ply"
    path.write_bytes(trimesh.Trimesh(VERTICES, TRIANGLES, process=False).export(file_type="ply"))
    assert bpy.ops.hoi.import_scan(filepath=str(path)) == {'FINISHED'}
    co, tris = mesh_arrays(fresh_file.view_layer.objects.active)
    np.testing.assert_allclose(co, VERTICES, atol=1e-7)
    np.testing.assert_array_equal(tris, TRIANGLES)


def test_ascii_ply_and_obj(fresh_file, tmp_path):
    ascii_ply = tmp_path / "a.ply"
    ascii_ply.write_text("ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
                         "property float z\nelement face 4\nproperty list uchar int vertex_indices\n"
                         "end_header\n" + "".join(f"{x} {y} {z}\n" for x, y, z in VERTICES)
                         + "".join(f"3 {a} {b} {c}\n" for a, b, c in TRIANGLES))
    obj_file = tmp_path / "b.obj"
    obj_file.write_text("# scan\n" + "".join(f"v {x} {y} {z}\n" for x, y, z in VERTICES)
                        + "vn 0 0 1\n" + "".join(f"f {a + 1}//1 {b + 1}//1 {c + 1}//1\n" for a, b, c in TRIANGLES))
    for path in (ascii_ply, obj_file):
        assert bpy.ops.hoi.import_scan(filepath=str(path)) == {'FINISHED'}
        co, tris = mesh_arrays(fresh_file.view_layer.objects.active)
        np.testing.assert_allclose(co, VERTICES, atol=1e-7)
        np.testing.assert_array_equal(tris, TRIANGLES)


def test_millimetre_files_are_scaled_to_metres(fresh_file, tmp_path):
    path = ply_binary(tmp_path / "mm.ply", vertices=VERTICES * 1000.0)
    assert bpy.ops.hoi.import_scan(filepath=str(path), unit='MILLIMETRES') == {'FINISHED'}
    co, _tris = mesh_arrays(fresh_file.view_layer.objects.active)
    np.testing.assert_allclose(co, VERTICES, atol=1e-6)


@pytest.mark.parametrize("name,content,message", [
    ("empty.ply", b"", r"empty\.ply: the file is empty"),
    ("notamesh.ply", b"solid cube\nfacet normal 0 0 1\n", r"notamesh\.ply: not a PLY or OBJ mesh"),
    ("cut.ply", None, r"cut\.ply: the PLY file ends inside element 'vertex'"),
    ("badindex.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", r"badindex\.obj: a face refers to vertex 8, "
                                                                 r"but the mesh has 3 vertices"),
    ("words.obj", b"v 0 zero 0\n", r"words\.obj: line 1: not an OBJ vertex or face"),
    ("missing.ply", "missing", r"missing\.ply: no such file"),
])
def test_bad_files_cancel_and_change_nothing(fresh_file, tmp_path, name, content, message):
    bpy.ops.hoi.add_hand()
    path = tmp_path / name
    if content is None:
        ply_binary(path)
        path.write_bytes(path.read_bytes()[:-70])
    elif content != "missing":
        path.write_bytes(content)
    before = fingerprint()
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.hoi.import_scan(filepath=str(path))
    assert fingerprint() == before
