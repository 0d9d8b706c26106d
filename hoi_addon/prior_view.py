"""The prior's samples in the viewport, coloured by density (thesis figure 5.12; issue 5's Prior & Grasp).

Show Prior Samples (``operators/show_prior.py``) puts the observed segment poses of a prior
(``core.prior.HandPrior.samples``, M frames x 16 segments, in the object's frame) around the
object as one point per segment pose, at the segment frame's origin (its proximal joint, the
hand model's convention). Each point's colour is its pose's density under its segment's own
prior (eq. 5.2, ``HandPrior.sample_log_densities``): the figure's "probability with respect to
the density defined by the prior itself", red for low and green for high. The densities span
many orders of magnitude, so the colour runs linearly in log density from the segment's least
to its most typical sample (each segment by itself: a fingertip's density is not comparable to
the palm's), over at least 0.01 nat (``MIN_SPAN``). With the thesis's kernel widths (ten times
the largest nearest-neighbour gap) a prior's samples differ little in density: the tracked cup
of ``make demo`` spans 0.12 nat (a factor 1.13) at most, so the colours show where a segment's
samples are more typical, not by how much; ``show_prior_samples`` returns the span.

The cloud is a mesh of loose vertices (``hoi_addon.pointcloud.set_points``) with the point
attributes ``hoi_color`` (sRGB), ``hoi_density`` (the 0..1 value the colour comes from) and
``hoi_segment`` (0..15, ``shared/spec/hand-model.md``'s order), turned into points of
``SAMPLE_RADIUS`` by a geometry-nodes modifier with a material reading ``hoi_color`` (Material
Preview and Rendered show the colours). It is parented to the object so it moves with it (the
parent's scale divided out: a prior is in metres), named "<object> Prior Samples" and marked
with ``hoi_prior_samples`` = the prior's path; showing a prior again on the same object
replaces that cloud's points rather than adding a second one.
"""

from __future__ import annotations

import os

import bpy
import numpy as np
from mathutils import Matrix

from .grasping import same_mesh, stored_path
from .materials import attribute_color_material
from .object_tracking import mesh_object_problem, object_mesh, rigid_part
from .pointcloud import COLOR_ATTRIBUTE, set_points

PROP_PRIOR_SAMPLES = "hoi_prior_samples"
DENSITY_ATTRIBUTE = "hoi_density"
SEGMENT_ATTRIBUTE = "hoi_segment"
SAMPLE_RADIUS = 0.0015          # metres: a point a little under a fingertip's radius
MATERIAL = "HOI Prior Samples"
GEOMETRY_NODES = "HOI Prior Samples"
MIN_SPAN = 0.01                 # nats: density differences under 1 % are shown as none

LOW = np.array([0.85, 0.05, 0.05])     # red: the least typical sample of its segment
MID = np.array([0.95, 0.85, 0.10])     # yellow
HIGH = np.array([0.05, 0.75, 0.15])    # green: the most typical


def relative_log_density(log_density: np.ndarray) -> np.ndarray:
    """(M, 16) log densities -> (M, 16) in 0..1, per segment (column) from its least (0) to its most
    typical sample (1), linear in log density. The span is at least MIN_SPAN nats: a segment whose
    samples are all equally likely (a palm held still on the object) stays green instead of
    rounding differences being stretched from red to green."""
    top = log_density.max(axis=0, keepdims=True)
    span = np.maximum(top - log_density.min(axis=0, keepdims=True), MIN_SPAN)
    return np.clip(1.0 + (log_density - top) / span, 0.0, 1.0)


def density_colors(values: np.ndarray) -> np.ndarray:
    """(N,) in 0..1 -> (N, 3) sRGB: red (0) through yellow (0.5) to green (1), as figure 5.12."""
    t = np.clip(np.asarray(values, float), 0.0, 1.0)[:, None]
    return np.where(t < 0.5, LOW + (MID - LOW) * (2 * t), MID + (HIGH - MID) * (2 * t - 1))


def _geometry_nodes(material):
    """Loose vertices -> points of SAMPLE_RADIUS with ``material`` (made once per file)."""
    group = bpy.data.node_groups.get(GEOMETRY_NODES)
    if group is not None and group.bl_idname == 'GeometryNodeTree':
        return group
    group = bpy.data.node_groups.new(GEOMETRY_NODES, 'GeometryNodeTree')
    group.interface.new_socket("Geometry", in_out='INPUT', socket_type='NodeSocketGeometry')
    group.interface.new_socket("Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    nodes, links = group.nodes, group.links
    source, to_points = nodes.new("NodeGroupInput"), nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = SAMPLE_RADIUS
    set_material, sink = nodes.new("GeometryNodeSetMaterial"), nodes.new("NodeGroupOutput")
    set_material.inputs["Material"].default_value = material
    for x, node in enumerate((source, to_points, set_material, sink)):
        node.location = (200 * x, 0)
    links.new(source.outputs[0], to_points.inputs["Mesh"])
    links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], sink.inputs[0])
    return group


def show_prior_problem(context) -> str | None:
    """Why Show Prior Samples cannot run (a poll message), or None: the active object is a mesh object."""
    return mesh_object_problem(context.active_object, "show its prior")


def _cloud_of(obj):
    """The prior samples cloud already shown on ``obj`` (a child with ``hoi_prior_samples``), or None."""
    return next((c for c in obj.children if c.type == 'MESH' and PROP_PRIOR_SAMPLES in c.keys()), None)


def show_prior_samples(obj, prior_path: str) -> dict:
    """Show the prior at ``prior_path`` (absolute) around ``obj`` as its density-coloured samples.

    Returns {"cloud": the object, "segments": 16, "samples": M, "own_mesh": whether ``obj``'s mesh
    is the prior's (else the samples sit where they would on the prior's object, which the
    caller says), "prior": the file's name, "span": the largest segment's log density range over
    its samples, nats}.
    Raises HoiError for a file that is not a prior.
    """
    from ..core.prior import HandPrior

    prior = HandPrior.load(prior_path)
    positions = np.asarray(prior.samples)[:, :, :3, 3]                  # (M, 16, 3) object frame, m
    log_density = prior.sample_log_densities()                           # (M, 16)
    values = relative_log_density(log_density)
    count, segments = values.shape
    cloud = _cloud_of(obj)
    if cloud is None:
        mesh = bpy.data.meshes.new(f"{obj.name} Prior Samples")
        mesh.materials.append(attribute_color_material(MATERIAL, COLOR_ATTRIBUTE, 0.6))
        cloud = bpy.data.objects.new(mesh.name, mesh)
        for collection in obj.users_collection:
            collection.objects.link(cloud)
        cloud.parent = obj
        cloud.modifiers.new("HOI Prior Points", 'NODES').node_group = _geometry_nodes(mesh.materials[0])
    # the object's frame without its scale (the prior is in metres), as the grasp is placed
    world = np.array(obj.matrix_world, dtype=float)
    cloud.matrix_parent_inverse = Matrix((np.linalg.inv(world) @ rigid_part(world)).tolist())
    cloud.matrix_basis = Matrix.Identity(4)
    set_points(cloud.data, positions.reshape(-1, 3), density_colors(values.ravel()))
    for name, kind, data in ((DENSITY_ATTRIBUTE, 'FLOAT', values.ravel()),
                             (SEGMENT_ATTRIBUTE, 'INT', np.tile(np.arange(segments), count))):
        attribute = cloud.data.attributes.get(name) or cloud.data.attributes.new(name, kind, 'POINT')
        attribute.data.foreach_set("value", data.astype(np.float32 if kind == 'FLOAT' else np.int32))
    cloud[PROP_PRIOR_SAMPLES] = stored_path(prior_path)
    own = same_mesh(prior, object_mesh(obj)[0])
    return {"cloud": cloud, "segments": segments, "samples": count, "own_mesh": own,
            "prior": os.path.basename(prior_path),
            "span": float(np.ptp(log_density, axis=0).max())}
