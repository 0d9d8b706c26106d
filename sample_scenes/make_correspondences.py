"""Write the correspondence files between the sample cups (thesis figure 5.6).

``python sample_scenes/make_correspondences.py`` writes
``sample_scenes/correspondences/<source>_to_<target>.json`` for every ordered
pair of cup_big, cup_medium and cup_tiny (6 files, ``shared/spec/grasp.md``).

The points are those a person would click (21 pairs, same labels on every
cup), computed from each cup's dimensions (``core.objects.make_object(name).info``)
and snapped onto the committed mesh ``sample_scenes/meshes/<cup>.ply``:

* handle (in the XZ plane, +X): the top and the bottom attachment (the
  crease where the handle's outer surface meets the wall), the outermost
  point, the inner point (the opening's side of the tube at mid height), the
  tube's left and right side (-Y, +Y) at mid height, and the handle's top
  and bottom (its outer surface at 75 degrees above / below mid height, a
  centimetre or so from the wall);
* rim: 4 points on top of the rim at 0, 90, 180, 270 degrees around +Z (0 is +X,
  over the handle);
* bottom: the centre and 4 points at 25 mm from it (same angles);
* body: 4 points on the outer wall at mid height (same angles; the one at 0
  degrees lies on the wall inside the handle's opening).

The three cups share the body, so the rim, bottom and body pairs do not move;
the handle pairs carry the deformation.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from core.objects import make_object  # noqa: E402
from core.scanning import read_mesh  # noqa: E402
from core.warp import Correspondences, write_correspondences  # noqa: E402

CUPS = ("cup_big", "cup_medium", "cup_tiny")
MESHES = ROOT / "sample_scenes" / "meshes"
OUT = ROOT / "sample_scenes" / "correspondences"
AROUND = (0.0, 90.0, 180.0, 270.0)


def clicked_points(name: str) -> tuple[list, np.ndarray]:
    """Labels and (21, 3) approximate points (metres, cup frame) on cup ``name``."""
    info = make_object(name).info
    r, h, w = info["radius"], info["height"], info["wall"]
    t = info["handle_tube_radius"]
    sx, sz = info["handle_semi_axes"]
    zc = info["handle_centre_z"]
    labels, points = [], []

    def add(label, p):
        labels.append(label)
        points.append(np.asarray(p, dtype=float))

    def outer(theta_deg):   # the handle's outer surface in the XZ plane
        th = np.radians(theta_deg)
        return (r + (sx + t) * np.cos(th), 0.0, zc + (sz + t) * np.sin(th))

    add("handle top attachment", (r + 0.0005, 0.0, zc + sz + t))
    add("handle bottom attachment", (r + 0.0005, 0.0, zc - sz - t))
    add("handle outermost point", outer(0.0))
    add("handle inner point", (r + sx - t, 0.0, zc))
    add("handle left side", (r + sx, -t, zc))
    add("handle right side", (r + sx, t, zc))
    add("handle top", outer(75.0))
    add("handle bottom", outer(-75.0))
    for a in AROUND:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        add(f"rim {a:.0f} deg", ((r - 0.5 * w) * c, (r - 0.5 * w) * s, h))
    add("bottom centre", (0.0, 0.0, 0.0))
    for a in AROUND:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        add(f"bottom {a:.0f} deg", (0.025 * c, 0.025 * s, 0.0))
    for a in AROUND:
        c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
        add(f"body {a:.0f} deg", (r * c, r * s, 0.5 * h))
    return labels, np.array(points)


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    meshes = {name: read_mesh(MESHES / f"{name}.ply") for name in CUPS}
    clicks = {name: clicked_points(name) for name in CUPS}
    for source in CUPS:
        for target in CUPS:
            if source == target:
                continue
            labels, src = clicks[source]
            _, tgt = clicks[target]
            pairs = Correspondences(src, tgt, labels).snapped(*meshes[source], *meshes[target],
                                                              max_distance=0.002)
            path = OUT / f"{source}_to_{target}.json"
            write_correspondences(path, pairs)
            print(path.relative_to(ROOT), len(pairs), "pairs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
