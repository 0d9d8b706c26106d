"""The four sample shots of issue #6 as data (thesis figures 6.10-6.13): what the artist keyed.

``sample_scenes/make_scenes.py`` turns each :class:`Shot` into ``sample_scenes/<name>.blend``
(Blender, the scene contract of ``shared/spec/scene.md``); this module is plain Python (numpy
and ``core``, no bpy), so core tests can build a shot's ``core.synthesis.ObjectAnimation``
without Blender (:func:`object_animation`) and train its model (:func:`train_model`).

Conventions (Blender's world: Z up, metres, radians; the table top at z = 0):

* ``object_keys`` [(frame, location (3,), rotation_euler XYZ (3,))]: every channel is keyed
  on every listed frame;
* ``articulation_keys`` {name: [(frame, value)]}: the custom property
  ``hoi_articulation_<name>`` (radians for the phone's lid, metres for the camera's lens);
* ``contacts`` [(segment, point (3,) object frame, [(frame, 0.0 or 1.0)])]: a contact Empty
  parented to the object at ``point`` (parent inverse identity, so its location is the point
  in the object's frame), ``hoi_contact`` keyed with constant interpolation.

**Keys and their evaluation (chosen so that both sides agree exactly).** Location, rotation
and articulation keys are Bezier keys whose two handles are flat (the key's value) and a
third of the interval to the neighbouring key long (Blender's ``FREE`` handle type, set by
make_scenes.py): every key is an ease in and out, as in the scripts of ``core.scenarios``.
With handles at a third of the interval the Bezier's x(t) is linear in t, so Blender's curve
between keys (f0, v0) and (f1, v1) is exactly ``v0 + (v1 - v0) * s * s * (3 - 2 s)`` with
``s = (f - f0) / (f1 - f0)``: the smoothstep :func:`key_value` evaluates; before the first and
after the last key the value is held (constant extrapolation). ``hoi_contact`` keys are
constant. tests/blender/test_sample_scenes.py checks that :func:`object_animation` equals
``hoi_addon.scene_input.read_object_animation`` of the committed .blend within 1e-6. (Blender's
default auto-clamped handles would need a copy of Blender's handle code here; flat handles
also keep every hold an exact hold, which the object's still / moving states need.)

Shot frames are ``frame_start .. frame_end`` (Blender frames, both included); the i-th frame
of an ObjectAnimation is Blender frame ``frame_start + i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "sample_scenes"
RECORDINGS = SCENES / "recordings"
MODELS = SCENES / "models"
FPS = 30


@dataclass
class Shot:
    """One sample shot (module docstring for the conventions).

    name : the .blend's stem; object : a core.objects name; object_label : the Blender object's name
    color : core.objects PALETTE name of its material; model : file name in sample_scenes/models/
    training : how the model is trained: {"recording": "cup.mcap", "scans": bool} or
        {"scenario": "pestle", "frames": (a, b), "single_state": True}
    passive : [(core.objects name, Blender name, location (3,), rotation_euler (3,), colour)]
        further meshes without hoi_model (the mortar)
    table : True: a table top (a plane at z = 0) under the action
    hand_location : where hoi.add_hand puts the rig (the 3D cursor), world metres
    camera : (location (3,), look-at point (3,), lens mm) of the render camera
    what : one line for the README; thesis : the thesis figure
    """

    name: str
    object: str
    object_label: str
    color: str
    frame_start: int
    frame_end: int
    object_keys: list
    articulation_keys: dict = field(default_factory=dict)
    contacts: list = field(default_factory=list)
    model: str = ""
    training: dict = field(default_factory=dict)
    passive: list = field(default_factory=list)
    table: bool = True
    hand_location: tuple = (0.0, 0.0, 0.0)
    camera: tuple = ((0.5, -0.5, 0.4), (0.0, 0.0, 0.05), 50.0)
    what: str = ""
    thesis: str = ""

    @property
    def frame_count(self) -> int:
        return self.frame_end - self.frame_start + 1

    @property
    def frames(self) -> np.ndarray:
        """(F,) the Blender frames of the shot."""
        return np.arange(self.frame_start, self.frame_end + 1)

    @property
    def model_path(self) -> Path:
        return MODELS / self.model

    @property
    def blend_path(self) -> Path:
        return SCENES / f"{self.name}.blend"


# =====================================================================================
# evaluation (what Blender computes from the keys)
# =====================================================================================
def key_value(keys, frames) -> np.ndarray:
    """Values of flat-handled Bezier keys [(frame, value or (k,) values)] at ``frames`` (F,):
    smoothstep between keys, held outside them. Returns (F,) or (F, k)."""
    times = np.array([k[0] for k in keys], float)
    values = np.array([np.asarray(k[1], float) for k in keys])
    if np.any(np.diff(times) <= 0):
        raise ValueError("key frames must strictly ascend")
    f = np.asarray(frames, float)
    out = np.empty((len(f),) + values.shape[1:])
    for i, x in enumerate(f):
        k = int(np.searchsorted(times, x, side="right")) - 1
        if k < 0:
            out[i] = values[0]
        elif k >= len(times) - 1:
            out[i] = values[-1]
        else:
            s = (x - times[k]) / (times[k + 1] - times[k])
            w = s * s * (3.0 - 2.0 * s)
            out[i] = values[k] + (values[k + 1] - values[k]) * w
    return out


def constant_value(keys, frames) -> np.ndarray:
    """Values of constant-interpolation keys [(frame, value)] at ``frames``: the last key at or
    before the frame (the first key's value before it)."""
    times = np.array([k[0] for k in keys], float)
    values = np.array([float(k[1]) for k in keys])
    idx = np.searchsorted(times, np.asarray(frames, float), side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def euler_xyz(rotation) -> np.ndarray:
    """(..., 3, 3) rotation of Blender's XYZ Euler angles (..., 3): Rz @ Ry @ Rx."""
    r = np.asarray(rotation, float)
    cx, cy, cz = np.cos(r[..., 0]), np.cos(r[..., 1]), np.cos(r[..., 2])
    sx, sy, sz = np.sin(r[..., 0]), np.sin(r[..., 1]), np.sin(r[..., 2])
    out = np.empty(r.shape[:-1] + (3, 3))
    out[..., 0, 0] = cy * cz
    out[..., 0, 1] = sx * sy * cz - cx * sz
    out[..., 0, 2] = cx * sy * cz + sx * sz
    out[..., 1, 0] = cy * sz
    out[..., 1, 1] = sx * sy * sz + cx * cz
    out[..., 1, 2] = cx * sy * sz - sx * cz
    out[..., 2, 0] = -sy
    out[..., 2, 1] = sx * cy
    out[..., 2, 2] = cx * cy
    return out


def object_pose(shot: Shot) -> np.ndarray:
    """(F, 4, 4) object -> world on the shot's frames."""
    frames = shot.frames
    loc = key_value([(f, np.asarray(l, float)) for f, l, _ in shot.object_keys], frames)
    rot = key_value([(f, np.asarray(r, float)) for f, _, r in shot.object_keys], frames)
    out = np.zeros((len(frames), 4, 4))
    out[:, :3, :3] = euler_xyz(rot)
    out[:, :3, 3] = loc
    out[:, 3, 3] = 1.0
    return out


def articulation(shot: Shot) -> dict:
    """{name: (F,)} the articulation values on the shot's frames."""
    return {name: key_value(keys, shot.frames) for name, keys in shot.articulation_keys.items()}


#: the parts an articulation moves, per object: {articulation: (suffix, part names)}; make_scenes.py
#: builds them as a child mesh "<object_label> <suffix>" whose rotation (hinge) or location
#: (slide) a driver takes from the object's hoi_articulation_<name>; the other parts are the
#: object's own mesh
MOVING_PARTS = {"phone": {"lid": ("Lid", ("lid", "screen"))},
                "camera": {"lens": ("Lens", ("lens", "glass"))}}


def parts_mesh(model, names):
    """(vertices (V, 3), faces (T, 3), face colours (T, 3)) of the rest geometry of the parts
    ``names`` of a core.objects.ObjectModel, in the order of ``model.parts``."""
    verts, faces, colors, offset = [], [], [], 0
    for p in model.parts:
        if p.name in names:
            verts.append(p.vertices)
            faces.append(p.faces + offset)
            colors.append(np.broadcast_to(p.color, (len(p.faces), 3)))
            offset += len(p.vertices)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(colors)


def fixed_part_names(shot: Shot) -> list:
    """The parts of the object's own mesh (those no articulation moves)."""
    from core.objects import make_object

    moved = {p for _, names in MOVING_PARTS.get(shot.object, {}).values() for p in names}
    return [p.name for p in make_object(shot.object).parts if p.name not in moved]


def object_parts(shot: Shot) -> list:
    """[core.intersection.Part] as hoi_addon.scene_input reads them from the shot's .blend: the
    object's own mesh (still in its frame: poses None), then per articulation the child mesh of
    the parts it moves, its surface as it lies on the first frame and its poses relative to that
    (T(value on the frame) @ T(value on the first frame)^-1, object frame)."""
    from core.graspmetrics import ObjectSurface
    from core.intersection import Part
    from core.objects import make_object

    model = make_object(shot.object)
    v, f, _ = parts_mesh(model, fixed_part_names(shot))
    parts = [Part(ObjectSurface(v, f, what=f"mesh {shot.object_label!r}"))]
    values = articulation(shot)
    for name, (suffix, names) in MOVING_PARTS.get(shot.object, {}).items():
        art = model.articulations[name]
        v, f, _ = parts_mesh(model, names)
        first = art.transform(values[name][0])
        posed = v @ first[:3, :3].T + first[:3, 3]
        poses = np.stack([art.transform(x) for x in values[name]]) @ np.linalg.inv(first)
        still = np.allclose(poses, np.eye(4)[None], atol=1e-9)
        parts.append(Part(ObjectSurface(posed, f, what=f"mesh {shot.object_label + ' ' + suffix!r}"),
                          None if still else poses))
    return parts


def object_animation(shot: Shot, parts: bool = True):
    """The shot's core.synthesis.ObjectAnimation, as Blender evaluates the keys (module docstring);
    parts: with the object's meshes for the intersection avoidance (:func:`object_parts`), as
    hoi_addon.scene_input gives them."""
    from core.synthesis import ContactWish, ObjectAnimation

    frames = shot.frames
    # scene_input orders the contact Empties by name: contact_name(i) sorts as i
    contacts = [ContactWish(segment, constant_value(keys, frames) >= 0.5, np.asarray(point, float))
                for segment, point, keys in shot.contacts]
    return ObjectAnimation(FPS, object_pose(shot), articulation(shot), contacts,
                           object_parts(shot) if parts else None)


def contact_name(shot: Shot, index: int) -> str:
    """The Blender name of contact Empty ``index`` (names sort in the order of ``shot.contacts``)."""
    segment = shot.contacts[index][0]
    return f"Contact {index:02d} {segment}"


# =====================================================================================
# training
# =====================================================================================
def object_mesh(shot: Shot):
    """(vertices (V, 3), faces (T, 3)) of the object at rest (core.objects, exact)."""
    from core.objects import make_object

    vertices, faces, _ = make_object(shot.object).mesh()
    return vertices, faces


def train_model(shot: Shot, progress=None):
    """Train the shot's model as ``shot.training`` says; returns a core.animation.TrainedObject."""
    from core.animation import demonstration_from_scenario, iter_train_object
    from core.jobs import run_with

    t = shot.training
    if "recording" in t:
        job = iter_train_object([RECORDINGS / t["recording"]], mesh=object_mesh(shot), name=shot.object,
                                scans=t.get("scans"))
    else:
        from core.scenarios import make_scenario

        demo = demonstration_from_scenario(make_scenario(t["scenario"]), frames=tuple(t["frames"]),
                                           name=shot.object)
        job = iter_train_object([demo], mesh=object_mesh(shot), name=shot.object,
                                single_state=bool(t.get("single_state")))
    return run_with(job, progress)


# =====================================================================================
# the shots
# =====================================================================================
def _deg(*values):
    return tuple(float(np.radians(v)) for v in values)


def _cup_pour() -> Shot:
    # the big cup on the table, handle toward +X; lifted, tilted about its own X axis (the axis
    # through the handle, horizontal) by 95 degrees, pouring on slowly to 100 (the hold: it keeps
    # turning a little so that the cup stays "moving", core.objectstates.motion), tilted back,
    # put down where it stood; the hand lets go after it lands (the learned release)
    rest, up = (0.0, 0.0, 0.0), (0.0, 0.0, 0.10)
    keys = [(1, rest, _deg(0, 0, 0)), (60, rest, _deg(0, 0, 0)), (80, up, _deg(0, 0, 0)),
            (102, (0.0, -0.03, 0.14), _deg(95, 0, 0)), (110, (0.0, -0.03, 0.14), _deg(100, 0, 0)),
            (132, up, _deg(0, 0, 0)), (152, rest, _deg(0, 0, 0)), (195, rest, _deg(0, 0, 0))]
    return Shot("cup_pour", "cup_big", "Cup", "red", 1, 195, keys,
                model="cup_big.hoimodel", training={"recording": "cup.mcap"},
                hand_location=(0.25, 0.0, 0.0),
                camera=((0.42, -0.46, 0.3), (0.03, 0.0, 0.1), 40.0),
                what="the big cup is lifted, poured (tilted 95-100 degrees about the handle's axis while held, "
                     "held a moment), tilted back and put down; pouring was never observed",
                thesis="6.12")


#: the number the phone_dial shot dials
PHONE_DIGITS = "25814"
#: contact points stand this far off the key tops (outward, object +Z)
KEY_OFFSET = 0.0003
PHONE_REST_Z = 0.07          # the phone's back above the table while it lies in the hand resting on it


def _phone_dial() -> Shot:
    from core.objects import make_object
    from core.scenarios import PHONE_OPEN_STATE, PHONE_PUSH

    phone = make_object("phone")
    low, high = (0.0, 0.0, PHONE_REST_Z), (0.0, -0.04, 0.22)
    flat, shown = _deg(0, 0, 0), _deg(40, 0, 0)       # keypad up; tilted toward the camera (-Y)
    keys = [(1, low, flat), (20, low, flat), (50, high, shown), (228, high, shown), (258, low, flat),
            (275, low, flat)]
    # the lid as in the phone scenario: the thumb pushes it PHONE_PUSH, then it swings open
    lid = [(1, 0.0), (56, 0.0), (70, PHONE_PUSH), (82, PHONE_OPEN_STATE), (188, PHONE_OPEN_STATE), (214, 0.0)]
    contacts = []
    first, per_digit, active = 100, 14, 5
    for i, d in enumerate(PHONE_DIGITS):
        point = np.asarray(phone.features[f"key_{d}"], float) + (0.0, 0.0, KEY_OFFSET)
        a = first + i * per_digit
        contacts.append(("thumb_dp", tuple(float(v) for v in point),
                         [(1, 0.0), (a, 1.0), (a + active, 0.0)]))
    return Shot("phone_dial", "phone", "Phone", "green", 1, 275, keys, {"lid": lid}, contacts,
                model="phone.hoimodel", training={"recording": "phone.mcap"},
                hand_location=(0.25, 0.0, 0.0),
                camera=((0.1, -0.5, 0.34), (0.0, 0.0, 0.17), 35.0),
                what=f"the clamshell phone is picked up (never observed: the phone moves), opened, "
                     f"{PHONE_DIGITS} dialed with the thumb through contact empties on the keys, closed, "
                     f"put down",
                thesis="6.13")


def _camera_zoom() -> Shot:
    from core.objects import CAMERA_LENS_TRAVEL

    held = (0.0, 0.0, 0.18)
    keys = [(1, held, _deg(0, 0, 0)), (70, (0.01, 0.0, 0.19), _deg(0, 0, 8)), (150, (-0.01, 0.01, 0.18), _deg(3, 0, -5)),
            (230, held, _deg(0, 0, 0))]
    out = CAMERA_LENS_TRAVEL
    # twice out and back, each travel over 14 frames (core.scenarios.CAMERA_LENS_FRAMES)
    lens = [(1, 0.0), (40, 0.0), (54, out), (90, out), (104, 0.0), (140, 0.0), (154, out), (190, out),
            (204, 0.0), (230, 0.0)]
    return Shot("camera_zoom", "camera", "Camera", "dark_grey", 1, 230, keys, {"lens": lens},
                model="camera.hoimodel", training={"recording": "camera.mcap"},
                hand_location=(-0.25, 0.0, 0.0), table=False,
                camera=((0.13, -0.33, 0.3), (-0.05, 0.0, 0.2), 45.0),
                what="the camera is held; its lens goes out and back twice (the finger presses the "
                     "button before each travel: the learned delay)",
                thesis="6.11")


def _mortar_pestle() -> Shot:
    from core.objects import make_object

    floor = float(make_object("mortar").features["bowl_bottom"][2])
    up, down = floor + 0.045, floor + 0.001
    spin = 20.0
    keys = [(1, (0.0, 0.0, up), _deg(0, 0, spin)), (15, (0.0, 0.0, down), _deg(0, 0, spin)),
            (25, (0.0, 0.0, up), _deg(0, 0, spin)), (39, (0.003, 0.0, down), _deg(0, 4, spin)),
            (49, (0.0, 0.0, up), _deg(0, 0, spin)), (63, (0.0, 0.003, down), _deg(-4, 0, spin)),
            # grinding: the pestle leans and goes round the bowl
            (75, (0.008, 0.0, floor + 0.004), _deg(0, 12, spin)),
            (87, (0.0, 0.008, floor + 0.004), _deg(-12, 0, spin)),
            (99, (-0.008, 0.0, floor + 0.004), _deg(0, -12, spin)),
            (111, (0.0, -0.008, floor + 0.004), _deg(12, 0, spin)),
            (123, (0.0, 0.0, up), _deg(0, 0, spin)), (135, (0.0, 0.0, up), _deg(0, 0, spin))]
    return Shot("mortar_pestle", "pestle", "Pestle", "wood", 1, 135, keys,
                model="pestle.hoimodel",
                training={"scenario": "pestle", "frames": (30, 31), "single_state": True},
                passive=[("mortar", "Mortar", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "stone")],
                hand_location=(0.25, 0.0, 0.0),
                camera=((0.36, -0.44, 0.34), (0.0, 0.0, 0.1), 45.0),
                what="crushing: the pestle strikes the mortar's floor three times, then grinds round the "
                     "bowl; the hand was learned from a single observed frame of the pestle scenario",
                thesis="6.10")


def make_shots() -> dict:
    """{name: Shot} of the four sample shots, in the README's order."""
    return {s.name: s for s in (_cup_pour(), _phone_dial(), _camera_zoom(), _mortar_pestle())}


SHOT_NAMES = ("cup_pour", "phone_dial", "camera_zoom", "mortar_pestle")


def shot(name: str) -> Shot:
    shots = make_shots()
    if name not in shots:
        raise KeyError(f"unknown shot {name!r}; choose one of {', '.join(SHOT_NAMES)}")
    return shots[name]


__all__ = ["Shot", "FPS", "SHOT_NAMES", "make_shots", "shot", "key_value", "constant_value", "euler_xyz",
           "object_pose", "articulation", "object_animation", "object_parts", "MOVING_PARTS",
           "parts_mesh", "fixed_part_names", "contact_name", "object_mesh", "train_model",
           "PHONE_DIGITS"]
