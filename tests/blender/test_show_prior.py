"""hoi.show_prior: a prior's samples around its object, coloured by density (thesis figure 5.12).

The priors are the one test_synthesize_grasp builds (the core's prior of an 8-frame synthetic cup
capture, ground truth: the held hand does not move on the cup, so every sample is as likely as
the next) and that capture's sequence with 1 mm of noise on every segment's position and its
first frame 12 mm aside, with 3 mm kernels: that frame's poses are the least likely (about log 7
nats under the others).
The scene is that capture imported, so its cup is the prior's own object, animated and off the
origin on the current frame. The expected densities come from the core's eq. 5.2
(``HandPrior.log_density`` of each segment at its own samples).
"""

import bpy
import numpy as np
import pytest
from tests.blender.scene_tools import scene_fingerprint
from tests.blender.test_synthesize_grasp import ROOT, _activate, capture, prior_file, scene  # noqa: F401 (fixtures)

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def noisy_prior(capture, tmp_path_factory):
    from dataclasses import replace

    from hoi_animator.core.prior import build_prior, sequence_from_recording

    sequence = sequence_from_recording(str(capture))
    segments = sequence.segments.copy()
    segments[:, :, :3, 3] += np.random.default_rng(0).normal(0.0, 0.001, segments[:, :, :3, 3].shape)
    segments[0, :, 0, 3] += 0.012                                 # one frame 12 mm aside: the atypical pose
    path = tmp_path_factory.mktemp("show_prior") / "noisy_prior.npz"
    build_prior([replace(sequence, segments=segments)], min_sigma=0.003, max_sigma=0.003).save(path)
    return path


def _clouds(obj):
    return [c for c in obj.children if "hoi_prior_samples" in c.keys()]


def _world_points(cloud):
    co = np.empty(3 * len(cloud.data.vertices))
    cloud.data.vertices.foreach_get("co", co)
    world = np.array(cloud.matrix_world)
    return co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]


def _point_values(cloud, name, width=1):
    data = cloud.data.attributes[name].data
    out = np.empty(width * len(data))
    data.foreach_get("color_srgb" if width == 4 else "value", out)
    return out.reshape(-1, width) if width > 1 else out


def test_every_sample_around_its_object_coloured_by_density(scene, noisy_prior):
    from hoi_animator.core.prior import HandPrior
    from hoi_animator.hoi_addon.object_tracking import rigid_part

    prior = HandPrior.load(noisy_prior)
    samples = prior.samples[:, :, :3, 3]                          # (M, 16, 3) object frame
    assert np.linalg.norm(np.array(scene.matrix_world)[:3, 3]) > 0.1
    assert bpy.ops.hoi.show_prior.poll()
    assert bpy.ops.hoi.show_prior(prior_path=str(noisy_prior)) == {'FINISHED'}
    (cloud,) = _clouds(scene)
    assert cloud.name == "cup Object Prior Samples" and cloud.modifiers[0].type == 'NODES'
    bpy.context.view_layer.update()
    world = rigid_part(scene.matrix_world)
    expected = samples.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3]
    np.testing.assert_allclose(_world_points(cloud), expected, atol=1e-6)
    segment = _point_values(cloud, "hoi_segment").reshape(len(samples), 16)
    assert (segment == np.arange(16)).all()
    density = _point_values(cloud, "hoi_density").reshape(len(samples), 16)
    color = _point_values(cloud, "hoi_color", 4).reshape(len(samples), 16, 4)
    spread = 0
    for s in range(16):                       # eq. 5.2 at each segment's own samples, from the core
        log_p = prior.log_density(s, prior.samples[:, s])
        span = max(log_p.max() - log_p.min(), 0.01)               # at least 0.01 nat (MIN_SPAN)
        np.testing.assert_allclose(density[:, s], 1.0 + (log_p - log_p.max()) / span, atol=1e-5)
        top, bottom = color[np.argmax(log_p), s, :3], color[np.argmin(log_p), s, :3]
        assert top[1] > 0.6 and top[0] < 0.2                      # green: the most typical pose
        if log_p.max() - log_p.min() > 0.01:
            spread += 1
            assert bottom[0] > 0.6 and bottom[1] < 0.2            # red: the least
    assert spread == 16, "every segment's frame 12 mm aside should be the least likely by over a nat"
    assert (np.argmin(density, axis=0) == 0).all()
    bpy.context.scene.frame_set(6)                                # the cloud moves with its object
    bpy.context.view_layer.update()
    world = rigid_part(scene.matrix_world)
    np.testing.assert_allclose(_world_points(cloud)[:16], samples[0] @ world[:3, :3].T + world[:3, 3], atol=1e-6)
    assert bpy.ops.hoi.show_prior() == {'FINISHED'}               # again, hoi_prior's: the same cloud, refilled
    assert _clouds(scene) == [cloud] and len(cloud.data.vertices) == samples.size // 3
    # the ground-truth prior: its samples all equally likely (the held hand still on the cup), so all green
    density = _point_values(cloud, "hoi_density")
    color = _point_values(cloud, "hoi_color", 4)
    assert density.min() > 0.9 and (color[:, 1] > 0.6).all() and (color[:, 0] < 0.3).all()


def test_the_cloud_is_in_metres_on_a_scaled_object(scene, prior_file, capfd):
    """A scaled object (its mesh then not the prior's: a warning) keeps the samples in metres."""
    from hoi_animator.core.prior import HandPrior
    from hoi_animator.hoi_addon.object_tracking import rigid_part

    scene.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()
    assert bpy.ops.hoi.show_prior() == {'FINISHED'}
    out = capfd.readouterr().out
    assert ("Warning: 'cup Object' is not the prior's own object: its samples are shown where they lie on the "
            "prior's object (Synthesize Grasp warps them onto this one)") in out, out
    (cloud,) = _clouds(scene)
    bpy.context.view_layer.update()
    world = rigid_part(scene.matrix_world)
    samples = HandPrior.load(prior_file).samples[:, :, :3, 3].reshape(-1, 3)
    np.testing.assert_allclose(_world_points(cloud), samples @ world[:3, :3].T + world[:3, 3], atol=1e-6)


@pytest.mark.parametrize("case,message", [
    ("missing", r"missing\.npz: the prior in 'hoi_prior' of 'cup Object' does not exist"),
    ("not a prior", r"not_a_prior\.npz: not a prior file \(a \.npz written by 'hoi prior build'\)"),
    ("a hand", r"'HOI Hand\.R' is a HOI hand: select the object's mesh to show its prior"),
])
def test_bad_priors_are_refused_and_change_nothing(scene, case, message, tmp_path):
    if case == "missing":
        scene["hoi_prior"] = str(tmp_path / "missing.npz")
    elif case == "not a prior":
        (tmp_path / "not_a_prior.npz").write_bytes(b"no zip here")
        scene["hoi_prior"] = str(tmp_path / "not_a_prior.npz")
    else:
        _activate(bpy.data.objects["HOI Hand.R"])
    before = scene_fingerprint()
    if case == "a hand":
        assert not bpy.ops.hoi.show_prior.poll()
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.hoi.show_prior()
    else:
        with pytest.raises(RuntimeError, match=message):
            bpy.ops.hoi.show_prior()
    assert scene_fingerprint() == before and not _clouds(scene)
