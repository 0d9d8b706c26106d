"""Benchmark: grasp synthesis from a transferred prior (issue 5, thesis 5.6.2, figures 5.14-5.17).

What issue 5 asks ("What it must show"):

* Transfer (figures 5.14, 5.15): a prior from one person on one cup synthesizes a grasp
  for another cup and another hand, both directions between cup_big and cup_medium:
  maximum penetration <= 2 mm, every segment that touched the handle in training within
  2 mm of the target's surface, anatomical violation <= 10 degrees.
* The failure and its cure (figures 5.16, 5.17): a prior from six two-finger sequences
  on cup_medium, warped to cup_tiny, is flagged by the intersection metric; adding one
  one-finger sequence (a large hand, ``handle_fingers=1``) yields a valid grasp.
* Speed: grasp synthesis <= 2 s on this machine (thesis: about 30 s).

Training data: ground truth of ``core.scenarios``' cup scenario (``core.prior.training_sequences``,
the firmly held frames chosen by ``firm_grasp_frames``), hands ``core.scenarios.persons(7)``.
Targets: the committed meshes ``sample_scenes/meshes`` and correspondences
``sample_scenes/correspondences``, exactly what ``hoi grasp`` reads.

"Touched the handle in training": the segments whose skin (core.graspmetrics' contact
distance on the skinned hand) is within TOUCH_MM = 1 mm of the training cup in the middle
firmly held frame; the prior's own contact sets (tracker capsules within 3 mm) are wider
(e.g. ring_pp on cup_big, whose skin stays 4.6 mm away in the ground truth itself).
Metrics are those of core.graspmetrics on the closed (snapped) hand, plus the fingers'
self-intersection: core.grasp.finger_overlap, the deepest overlap of two different fingers' swept
spheres (middle and distal phalanges), mm.

Flag rule (figure 5.16): a grasp is flagged when the hand enters the object by more than
PENETRATION_MM, or two of its fingers enter each other by more than SELF_INTERSECTION_MM (the
same 2 mm), or its anatomical violation exceeds VIOLATION_DEG. The thesis describes its failure
as "strong self-intersection of two fingers in the tiny handle (violating intersection
constraints)"; the depth of that self-intersection is the intersection metric between the hand's
own parts, as the penetration depth is between the hand and the object. Measured (seeds 0-2):
the flagged two-finger grasps 4.2-5.0 mm, every valid grasp of this benchmark at most 0.4 mm. The
penetration volume is reported but not part of the rule: the third seed's failure has 0.18 cm^3,
the valid grasps up to 0.08 cm^3, too close for a threshold that would not be fitted to these runs.
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import ROOT, bench_main, statistics, summary  # noqa: E402

PENETRATION_MM = 2.0
SELF_INTERSECTION_MM = 2.0
CONTACT_MM = 2.0
VIOLATION_DEG = 10.0
SPEED_S = 2.0
TOUCH_MM = 1.0
SEEDS = (0, 1, 2)
#: (source cup, training person, target cup, target hand person)
TRANSFERS = (("cup_big", 0, "cup_medium", 1), ("cup_medium", 1, "cup_big", 3))
#: informative: a large hand on the medium handle (two of its fingers do not fit, figure 5.16's cause)
LARGE_HAND = ("cup_big", 0, "cup_medium", 2)
IMAGES = ROOT / "docs" / "images"
CPU_SECONDS = []


def mesh(name):
    from core.scanning import read_mesh

    return read_mesh(ROOT / "sample_scenes" / "meshes" / f"{name}.ply")


def touched_in_training(sequences, what_mm=TOUCH_MM) -> list:
    """Names of the segments whose skin touches the training object in any sequence's
    middle frame (contact distance <= what_mm)."""
    from core.graspmetrics import ObjectSurface, grasp_metrics
    from core.handmodel import SEGMENT_NAMES

    names = set()
    for seq in sequences:
        surface = ObjectSurface(seq.mesh_vertices, seq.mesh_faces)
        m = grasp_metrics(seq.anatomy, seq.segments[len(seq.segments) // 2], surface,
                          contact_segments=list(SEGMENT_NAMES[1:]))
        names |= {n for n, d in m["contact_mm"].items() if d <= what_mm}
    return [n for n in SEGMENT_NAMES if n in names]


def transfer(prior, source_cup, target_cup, hand):
    """The prior retargeted to ``hand`` and warped to ``target_cup``; its ObjectSurface."""
    from core.graspmetrics import ObjectSurface
    from core.warp import MeshWarp, read_correspondences

    tv, tf = mesh(target_cup)
    pairs = read_correspondences(ROOT / "sample_scenes" / "correspondences" / f"{source_cup}_to_{target_cup}.json")
    warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, tv, tf, pairs)
    return prior.retargeted(hand).warped(warp), ObjectSurface(tv, tf, what=target_cup)


def synthesize(adapted, hand, surface, seed=0, contact_segments=None):
    """(GraspResult with metrics also for ``contact_segments``, seconds)."""
    from core.grasp import GraspSettings, synthesize_grasp
    from core.graspmetrics import grasp_metrics

    start, cpu = time.perf_counter(), time.process_time()
    result = synthesize_grasp(adapted, hand, surface, GraspSettings(seed=seed))
    seconds = time.perf_counter() - start
    CPU_SECONDS.append(time.process_time() - cpu)
    if contact_segments:
        result.metrics["contact_mm"].update(
            grasp_metrics(hand, result.segment_poses, surface, contact_segments=contact_segments)["contact_mm"])
    return result, seconds


def self_intersection_mm(result, hand) -> float:
    """The deepest overlap of two different fingers of the grasp (core.grasp.finger_overlap), mm."""
    from core.grasp import finger_overlap

    return 1000.0 * float(finger_overlap(hand, result.segment_poses[None])[0])


def judge(result, touched, hand) -> tuple[bool, str]:
    m = result.metrics
    worst = max((m["contact_mm"][n] for n in touched), default=0.0)
    fingers = self_intersection_mm(result, hand)
    ok = (m["max_penetration_mm"] <= PENETRATION_MM and worst <= CONTACT_MM
          and m["anatomical_violation_deg"] <= VIOLATION_DEG and fingers <= SELF_INTERSECTION_MM)
    return ok, (f"penetration {m['max_penetration_mm']:.2f} mm, worst contact {worst:.2f} mm, "
                f"violation {m['anatomical_violation_deg']:.1f} deg, fingers into each other {fingers:.2f} mm")


def picture(path, adapted, result, surface, title):
    """A 3D scatter: the warped prior's segment origins, the grasp's keypoints and bones, the mesh."""
    import numpy as np

    from core.handmodel import SEGMENT_KEYPOINTS
    from core.plots import pyplot

    plt = pyplot()
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    v = surface.vertices
    ax.plot_trisurf(v[:, 0], v[:, 1], v[:, 2], triangles=surface.faces, color="0.8", alpha=0.2, linewidth=0)
    o = adapted.samples[:, :, :3, 3].reshape(-1, 3)
    ax.scatter(o[:, 0], o[:, 1], o[:, 2], s=2, c="tab:orange", alpha=0.5, label="warped prior (segment origins)")
    k = result.keypoints
    for a, b in SEGMENT_KEYPOINTS[1:]:
        ax.plot(*k[[a, b]].T, c="tab:blue", lw=2)
    for a, b in ((0, 1), (0, 5), (0, 17), (5, 9), (9, 13), (13, 17)):
        ax.plot(*k[[a, b]].T, c="tab:blue", lw=1)
    ax.scatter(k[:, 0], k[:, 1], k[:, 2], s=8, c="tab:blue", label="synthesized grasp")
    both = np.concatenate([k, v[v[:, 0] > 0.0]])
    lo, hi = both.min(axis=0) - 0.01, both.max(axis=0) + 0.01
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.view_init(elev=25, azim=-35)
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run():
    from core.prior import build_prior, training_sequences
    from core.scenarios import persons

    people = persons(7)
    rows, notes, times = [], [], []
    ok_all = True
    IMAGES.mkdir(parents=True, exist_ok=True)

    # -- transfer, both directions ----------------------------------------------------
    for source, person, target, hand_index in TRANSFERS:
        sequences = training_sequences(source, [people[person]])
        touched = touched_in_training(sequences)
        prior = build_prior(sequences)
        hand = people[hand_index]
        adapted, surface = transfer(prior, source, target, hand)
        verdicts = []
        for seed in SEEDS:
            result, seconds = synthesize(adapted, hand, surface, seed, touched)
            times.append(seconds)
            ok, text = judge(result, touched, hand)
            ok_all &= ok
            verdicts.append((ok, text, result))
        label = (f"{source} (person {person}, {1000 * people[person].hand_length:.0f} mm hand) -> {target}, "
                 f"hand of person {hand_index} ({1000 * hand.hand_length:.0f} mm)")
        for seed, (ok, text, _) in zip(SEEDS, verdicts):
            rows.append((f"{label}, seed {seed}",
                         f"penetration <= {PENETRATION_MM:g} mm, touched segments <= {CONTACT_MM:g} mm, "
                         f"violation <= {VIOLATION_DEG:g} deg (fingers into each other <= "
                         f"{SELF_INTERSECTION_MM:g} mm)", text + (" (met)" if ok else " (MISSED)")))
        contacts = verdicts[0][2].metrics["contact_mm"]
        notes.append(f"{source} -> {target}: touched in training ({TOUCH_MM:g} mm): {', '.join(touched)}; "
                     "seed 0 contact distances (mm): "
                     + ", ".join(f"{n} {contacts[n]:.2f}" for n in touched))
        picture(IMAGES / f"grasp_{source}_to_{target}.png", adapted, verdicts[0][2], surface,
                f"{source} -> {target}: warped prior and synthesized grasp")

    source, person, target, hand_index = LARGE_HAND
    sequences = training_sequences(source, [people[person]])
    touched = touched_in_training(sequences)
    hand = people[hand_index]
    adapted, surface = transfer(build_prior(sequences), source, target, hand)
    result, seconds = synthesize(adapted, hand, surface, 0, touched)
    times.append(seconds)
    _, text = judge(result, touched, hand)
    worst = max(touched, key=lambda n: result.metrics["contact_mm"][n])
    rows.append((f"{source} (person {person}) -> {target}, the large hand of person {hand_index} "
                 f"({1000 * hand.hand_length:.0f} mm), seed 0", "- (informative)",
                 f"{text} ({worst}); its index and middle proximal phalanges are "
                 f"{1000 * (hand.thickness[4] + hand.thickness[7]):.0f} mm thick together, the handle's opening "
                 "37 mm high: they do not both fit"))

    # -- the failure and its cure (figures 5.16, 5.17) ----------------------------------
    from core.anatomy import default_anatomy

    two = training_sequences("cup_medium", people[:6], seeds=tuple(range(6)))
    one = training_sequences("cup_medium", [people[6]], seeds=(6,), handle_fingers=1)
    hand = default_anatomy()
    cases = (("six two-finger sequences", two, "flag"),
             ("six two-finger + one one-finger sequence", two + one, "valid"),
             ("the one-finger sequence alone (reference)", one, None))
    for label, sequences, want in cases:
        prior = build_prior(sequences)
        adapted, surface = transfer(prior, "cup_medium", "cup_tiny", hand)
        results = [synthesize(adapted, hand, surface, seed)[0] for seed in SEEDS]
        pens = [r.metrics["max_penetration_mm"] for r in results]
        vols = [r.metrics["penetration_volume_cm3"] for r in results]
        viol = [r.metrics["anatomical_violation_deg"] for r in results]
        selfs = [self_intersection_mm(r, hand) for r in results]
        in_handle = [handle_fingers(r, "cup_tiny") for r in results]
        valid = [p <= PENETRATION_MM and v <= VIOLATION_DEG and f <= SELF_INTERSECTION_MM
                 for p, v, f in zip(pens, viol, selfs)]
        if want == "flag":
            ok = not any(valid)
            goal = (f"flagged: max penetration > {PENETRATION_MM:g} mm or fingers into each other > "
                    f"{SELF_INTERSECTION_MM:g} mm (or violation > {VIOLATION_DEG:g} deg)")
            verdict = f"{len(valid) - sum(valid)} of {len(valid)} seeds flagged"
        elif want == "valid":
            ok = all(valid)
            goal = (f"valid: penetration <= {PENETRATION_MM:g} mm, fingers into each other <= "
                    f"{SELF_INTERSECTION_MM:g} mm, violation <= {VIOLATION_DEG:g} deg")
            verdict = f"{sum(valid)} of {len(valid)} seeds valid"
        else:
            ok, goal, verdict = True, "- (informative)", f"{sum(valid)} of {len(valid)} seeds valid"
        ok_all &= ok
        rows.append((f"cup_medium prior from {label} -> cup_tiny (default hand), seeds {', '.join(map(str, SEEDS))}",
                     goal,
                     f"max penetration {', '.join(f'{p:.2f}' for p in pens)} mm, volume "
                     f"{', '.join(f'{v:.2f}' for v in vols)} cm^3, violation "
                     f"{', '.join(f'{v:.1f}' for v in viol)} deg, fingers into each other "
                     f"{', '.join(f'{v:.2f}' for v in selfs)} mm, fingers through the handle "
                     f"{', '.join(str(n) for n in in_handle)}: {verdict}"
                     + ("" if want is None else " (met)" if ok else " (MISSED)")))
        if want is not None:
            tag = "two_finger" if want == "flag" else "with_one_finger"
            picture(IMAGES / f"grasp_cup_tiny_{tag}.png", adapted, results[0], surface,
                    f"cup_medium -> cup_tiny, {label}")
    from core.objects import make_object

    info = make_object("cup_tiny").info
    notes.append(f"cup_tiny's handle opening is {1000 * info['handle_opening_width']:.0f} mm wide and "
                 f"{1000 * info['handle_opening_height']:.0f} mm high; the default hand's index phalanges are "
                 f"{', '.join(f'{1000 * hand.thickness[s]:.1f}' for s in (4, 5, 6))} mm thick (proximal, middle, "
                 "distal): one finger's middle and distal phalanges pass, two fingers do not (unless they "
                 "overlap each other: the closed-hand refinement's finger_overlap term penalises that, "
                 "but a two-finger prior whose contacts all lie inside the handle outweighs it, figure 5.16).")

    # -- speed ---------------------------------------------------------------------------
    median = statistics.median(times)
    ok_all &= median <= SPEED_S
    rows.append(("grasp synthesis (one grasp, metrics included)", f"<= {SPEED_S:g} s (thesis about 30 s on a GPU)",
                 summary(times, "s", 2) + (" (met)" if median <= SPEED_S else " (MISSED)")))
    from core.grasp import GraspSettings

    d = GraspSettings()
    notes.insert(0, f"Default GraspSettings ({d.init_samples} initial rows, {d.levels} rounds of {d.samples} + "
                    f"{d.hand_samples} whole-hand samples per segment, {d.refine_rounds} rounds of closed-hand "
                    f"refinement from two starts, {d.closing_rounds} rounds of contact closing); "
                    "wall-clock time of synthesize_grasp over the "
                    "transfer runs (the first run of a surface includes its distance grid, about 0.2 s), "
                    "warping and retargeting excluded (they are the prior's); CPU time "
                    f"{summary(CPU_SECONDS[:len(times)], 's', 2)} (open3d and BLAS use both cores). The "
                    "machine is shared: the wall time varies with the load. Pictures: "
                    "docs/images/grasp_*.png.")
    return {"title": "Grasp synthesis (transfer, failure and cure, speed)", "rows": rows, "notes": notes,
            "ok": bool(ok_all)}


def handle_fingers(result, cup="cup_tiny") -> int:
    """How many of index..little pass through the handle's opening: the finger's keypoint
    polyline (MCP, PIP, DIP, tip) crosses the handle's plane (y = 0) inside the opening
    (between the cup's wall and the handle's inner side, within its height)."""
    from core.objects import make_object

    info = make_object(cup).info
    r, zc = info["radius"], info["handle_centre_z"]
    width, height = info["handle_opening_width"], info["handle_opening_height"]
    k = result.keypoints
    count = 0
    for mcp in (5, 9, 13, 17):
        chain = k[mcp:mcp + 4]
        for a, b in zip(chain[:-1], chain[1:]):
            if a[1] * b[1] <= 0.0 and a[1] != b[1]:
                c = a + (b - a) * (a[1] / (a[1] - b[1]))
                if r < c[0] < r + width and abs(c[2] - zc) < 0.5 * height:
                    count += 1
                    break
    return count


if __name__ == "__main__":
    bench_main("grasp", run)
