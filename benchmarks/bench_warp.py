"""Benchmark: object warping between the sample cups (thesis 5.4.2, issue 5).

The thesis transfers a prior to a new cup by warping in about 10 s (3 GHz CPU
and a GeForce 8800 Ultra, section 5.6.2), of 35 s for the whole prior. This
measures, for every ordered pair of the sample cups (their committed meshes
and correspondence files in sample_scenes/):

* the fit (``MeshWarp.fit``: mesh checks, snapping, deformation, projection,
  relaxation, the extrapolating RBF field), median of 3;
* how well it lands: the largest distance of a warped visible vertex to the
  target cup's analytic surface (``core.objects``, independent of the
  meshes' triangles), the pairs' residuals, the extrapolating field's error
  at vertices it was not fitted to;
* offset preservation: points 5 mm outside the source handle (along the
  analytic surface normal) should land 5 mm outside the target cup;
* the speed of ``warp_points`` for 10^5 points and of ``warp_poses`` for a
  prior-sized set (21 sequences x 40 frames x 16 segments = 13,440 poses);
* the RBF's centre count (speed against the field of all visible vertices);
* a similarity (scale 1.2 and a shift), where the exact answer is known.
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import ROOT, bench_main, summary, timed  # noqa: E402

CUPS = ("cup_big", "cup_medium", "cup_tiny")
THESIS_WARP_S = 10.0
PRIOR_POSES = 21 * 40 * 16


def handle_offset_points(model, rng, count=400, gap=0.005):
    """(n, 3) points ``gap`` metres outside the handle of ``model`` along the analytic normal,
    from visible handle surface points at least 3 mm from the wall."""
    import numpy as np

    info = model.info
    path = model.part("handle").shape[1]
    t = info["handle_tube_radius"]
    k = rng.integers(5, len(path) - 5, count * 3)
    phi = rng.uniform(0, 2 * np.pi, count * 3)
    tangent = np.gradient(path, axis=0)[k]
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    a = np.cross(tangent, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(tangent, a)
    normal = np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b
    surface = path[k] + t * normal
    keep = (model.signed_distance(surface, parts=["body"]) > 0.003) & \
        (np.abs(model.signed_distance(surface)) < 1e-5)
    # outer side: the normal points away from the opening (away from the handle's centre)
    centre = np.array([info["radius"], 0.0, info["handle_centre_z"]])
    outer = np.einsum("nj,nj->n", normal, path[k] - centre) > 0
    return (surface + gap * normal)[keep][:count], outer[keep][:count]


def run():
    import numpy as np
    from scipy.interpolate import RBFInterpolator

    from core.objects import make_object
    from core.scanning import read_mesh
    from core.warp import Correspondences, MeshWarp, _farthest_points, read_correspondences

    rng = np.random.default_rng(5)
    meshes = {c: read_mesh(ROOT / "sample_scenes" / "meshes" / f"{c}.ply") for c in CUPS}
    models = {c: make_object(c) for c in CUPS}
    rows, notes = [], []
    fits, warps = [], {}
    for s in CUPS:
        for t in CUPS:
            if s == t:
                continue
            corr = read_correspondences(ROOT / "sample_scenes" / "correspondences" / f"{s}_to_{t}.json")
            sv, sf = meshes[s]
            tv, tf = meshes[t]
            times = timed(3, lambda: MeshWarp.fit(sv, sf, tv, tf, corr))
            fits += times
            warp = MeshWarp.fit(sv, sf, tv, tf, corr)
            warps[(s, t)] = warp
            visible = ~warp.hidden
            src, tgt = models[s], models[t]
            landed = np.abs(tgt.signed_distance((sv + warp.offsets)[visible]))
            residual = warp.report["pair_residual_mm"]
            handle = np.array([label.startswith("handle") for label in corr.labels])
            held = np.setdiff1d(np.nonzero(visible)[0], warp.centre_indices)
            field = np.linalg.norm(warp.warp_points(sv[held]) - (sv + warp.offsets)[held], axis=1)
            raw = np.linalg.norm(warp._field(sv[held]) - warp.offsets[held], axis=1)
            out, outer = handle_offset_points(src, rng)
            gap = tgt.signed_distance(warp.warp_points(out)) * 1000.0
            rows.append((f"{s} -> {t}: fit", f"thesis ~{THESIS_WARP_S:.0f} s for the whole prior",
                         summary(times, "s", 3)))
            rows.append((f"{s} -> {t}: warped visible vertices to the target surface (analytic)",
                         "on the surface", f"max {landed.max() * 1000:.3f} mm"))
            rows.append((f"{s} -> {t}: pairs' residuals", "pairs land on their targets",
                         f"handle max {residual[handle].max():.2f} mm, all max {residual.max():.2f} mm "
                         f"({corr.labels[int(np.argmax(residual))]})"))
            rows.append((f"{s} -> {t}: field at {len(held)} vertices it was not fitted to",
                         "close to the vertex offsets",
                         f"warp_points max {field.max() * 1000:.4f} mm; RBF alone median "
                         f"{np.median(raw) * 1000:.2f}, p99 {np.percentile(raw, 99) * 1000:.2f}, "
                         f"max {raw.max() * 1000:.2f} mm"))
            for name, sel in (("outer side", outer), ("opening side", ~outer)):
                g = gap[sel]
                rows.append((f"{s} -> {t}: {sel.sum()} points 5 mm outside the handle, {name}",
                             "5 mm outside the target",
                             f"median {np.median(g):.2f} mm (5-95 %: {np.percentile(g, 5):.2f}.."
                             f"{np.percentile(g, 95):.2f})"))
            tri = sv[sf[rng.integers(0, len(sf), 20_000)]]
            a, b = rng.random((2, 20_000, 1))
            flip = a + b > 1
            a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
            on = tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])
            on_handle = np.abs(src.signed_distance(on, parts=["handle"])) < 2e-4
            wall = src.signed_distance(on, parts=["body"])
            shares = []
            for mm in (1, 3, 6):
                sel = on_handle & (wall > mm * 1e-3)
                d = np.abs(tgt.signed_distance(warp.warp_points(on[sel]), parts=["handle"]))
                shares.append(f">= {mm} mm: {np.mean(d < 5e-4) * 100:.1f} % (max {d.max() * 1000:.2f} mm)")
            rows.append((f"{s} -> {t}: contact points on the handle, by distance from the wall",
                         "on the target's handle (within 0.5 mm)", "; ".join(shares)))
            rows.append((f"{s} -> {t}: coverage, relaxation",
                         "target covered; wall stays",
                         f"{warp.report['target_coverage'] * 100:.1f} % of target vertices within "
                         f"{warp.report['coverage_mm']:.1f} mm of a warped vertex; wall vertices slide "
                         f"at most {np.linalg.norm(warp.offsets[:len(src.part('body').vertices)], axis=1).max() * 1000:.1f} mm"))

    # speed of the field
    warp = warps[("cup_big", "cup_medium")]
    points = rng.uniform([-0.06, -0.06, -0.02], [0.1, 0.06, 0.12], (100_000, 3))
    t_points = timed(3, lambda: warp.warp_points(points))
    rows.append(("warp_points, 10^5 points in the cups' box (cup_big -> cup_medium)", "-",
                 summary(t_points, "s", 3)))
    poses = np.tile(np.eye(4), (PRIOR_POSES, 1, 1))
    poses[:, :3, 3] = rng.uniform([0.03, -0.04, 0.01], [0.1, 0.04, 0.1], (PRIOR_POSES, 3))
    lengths = rng.uniform(0.015, 0.09, PRIOR_POSES)
    t_poses = timed(3, lambda: warp.warp_poses(poses, lengths))
    rows.append((f"warp_poses, {PRIOR_POSES} poses (21 sequences x 40 frames x 16 segments)",
                 f"thesis ~{THESIS_WARP_S:.0f} s (with the mesh warp)", summary(t_poses, "s", 3)))
    rows.append(("fit, all 6 cup pairs", f"thesis ~{THESIS_WARP_S:.0f} s", summary(fits, "s", 3)))

    # centre count of the RBF field
    sv = warp.source_vertices
    visible = np.nonzero(~warp.hidden)[0]
    near = sv[rng.choice(visible, 20_000)] + rng.normal(0.0, 0.01, (20_000, 3))
    reference = RBFInterpolator(sv[visible], warp.offsets[visible], kernel="thin_plate_spline",
                                degree=1, smoothing=1e-9)(near)
    for n in (250, 500, 1000):  # default 500
        idx = visible[_farthest_points(sv[visible], n)]
        start = time.perf_counter()
        rbf = RBFInterpolator(sv[idx], warp.offsets[idx], kernel="thin_plate_spline", degree=1,
                              smoothing=1e-9)
        fitted = time.perf_counter() - start
        start = time.perf_counter()
        err = np.linalg.norm(rbf(near) - reference, axis=1) * 1000.0
        per = (time.perf_counter() - start) * 5.0
        rows.append((f"RBF field with {n} centres (default 500), points within ~2 cm of cup_big",
                     f"vs all {len(visible)} visible vertices",
                     f"fit {fitted * 1000:.0f} ms, 10^5 points {per:.2f} s; median {np.median(err):.3f} mm, "
                     f"p99 {np.percentile(err, 99):.2f} mm"))

    # similarity: exact answer known
    sv, sf = meshes["cup_medium"]
    scale, shift = 1.2, np.array([0.01, -0.02, 0.03])
    corr = read_correspondences(ROOT / "sample_scenes" / "correspondences" / "cup_medium_to_cup_big.json")
    sim = MeshWarp.fit(sv, sf, sv * scale + shift, sf,
                       Correspondences(corr.source, corr.source * scale + shift, corr.labels))
    vertex_err = np.abs(sv + sim.offsets - (sv * scale + shift)).max()
    pts = rng.uniform([-0.1, -0.1, -0.05], [0.15, 0.1, 0.15], (20_000, 3))
    d = np.min([np.abs(models["cup_medium"].signed_distance(pts, parts=[p.name]))
                for p in models["cup_medium"].parts], axis=0)
    pts = pts[d > 0.005]
    err = np.linalg.norm(sim.warp_points(pts) - (pts * scale + shift), axis=1) * 1000.0
    rows.append(("cup_medium -> itself x 1.2 + (10, -20, 30) mm: vertices", "exact",
                 f"max {vertex_err * 1000:.6f} mm"))
    rows.append(("... points 5 mm .. 15 cm off the cup", "exact",
                 f"median {np.median(err):.3f} mm, max {err.max():.2f} mm"))
    notes.append("Distances to the target are to the analytic cups of core.objects, for vertices "
                 "not inside another part (the handle's ends inside the wall are hidden and are "
                 "not checked against the analytic shape, which differs from the mesh there).")
    notes.append("On the opening side of a handle, the space between handle and wall changes "
                 "with the handle (cup_big's opening is 26 mm wide, cup_tiny's 18 mm): a point 5 mm "
                 "from the handle there cannot stay 5 mm from everything; the distance is to the "
                 "nearest surface, wall included.")
    notes.append("The extrapolating field is exact at its centres and corrected to the mesh warp "
                 "within 3 mm of the source surface; beyond that it is the RBF alone. Its largest "
                 "errors are at the handle's attachment, where the handle's offsets change "
                 "abruptly against the wall's.")
    return {"title": "Object warping between the sample cups (thesis 5.4.2)", "rows": rows, "notes": notes}


if __name__ == "__main__":
    bench_main("warp", run)
