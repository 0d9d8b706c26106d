"""``hoi grasp``: synthesize a grasp of a new object from a prior (thesis 5.4-5.5).

``hoi grasp PRIOR.npz --mesh TARGET.ply --correspondences PAIRS.json [--hand ANATOMY.json]
[--seed S] -o GRASP.json``

1. the prior (``core.prior.HandPrior.load``) with its object mesh and hands;
2. the target mesh (``core.scanning.read_mesh``), checked (``core.warp.check_object_mesh``:
   empty, not watertight, wrong units);
3. the correspondences (``core.warp.read_correspondences``, shared/spec/grasp.md) and the
   warp of the prior's mesh onto the target (``core.warp.MeshWarp.fit``);
4. the prior retargeted to the hand and warped to the target
   (``prior.retargeted(hand).warped(warp)``);
5. synthesis (``core.grasp.synthesize_grasp``), the metrics
   (``core.graspmetrics.grasp_metrics``: penetration, contacts of the segments that touched
   the object in the prior, anatomical violation) and the grasp file
   (``core.graspmetrics.write_grasp``).

Without ``--hand`` the hand is the prior's first anatomy (the hand of its first training
sequence): a prior built from one person grasps with that person's hand, and a grasp for
another hand must name it.
"""

from __future__ import annotations

from pathlib import Path

from .errors import ExportError, InvalidInputError
from .jobs import Progress, drive, nested


def _int_at_least(name, lo):
    def parse(text):
        try:
            value = int(text)
        except (TypeError, ValueError):
            raise InvalidInputError(f"{name} {text!r}: expected a whole number") from None
        if value < lo:
            raise InvalidInputError(f"{name} {value}: must be >= {lo}")
        return value
    return parse


def read_anatomy(path):
    """The Anatomy of a ``hoi anatomy`` / ``fit-anatomy`` JSON file (clear errors naming the file)."""
    from .anatomy import Anatomy
    from .cli_common import read_json

    return Anatomy.from_dict(read_json(path), source=str(path))


def grasp_job(prior_path, mesh_path, pairs_path, out_path, hand_path=None, settings=None):
    """The whole ``hoi grasp``: a generator yielding (step, total, label), returning
    (GraspResult, Anatomy of the hand)."""
    from .grasp import GraspSettings, iter_synthesize_grasp
    from .graspmetrics import ObjectSurface, write_grasp
    from .prior import HandPrior
    from .scanning import read_mesh
    from .warp import MeshWarp, check_object_mesh, read_correspondences

    settings = settings or GraspSettings()
    folder = Path(out_path).parent
    if not folder.is_dir():   # before the work, not after it
        raise ExportError(f"{out_path}: the folder {folder} does not exist; create it or choose another path")
    steps = 4 + settings.levels + settings.refine_rounds + 3   # loading, warping, retargeting + synthesis
    yield 0, steps, f"loading the prior {prior_path}"
    prior = HandPrior.load(prior_path)
    vertices, faces = read_mesh(mesh_path)
    check_object_mesh(vertices, faces, str(mesh_path))
    pairs = read_correspondences(pairs_path)
    if hand_path is not None:
        anatomy = read_anatomy(hand_path)
    else:
        if not prior.anatomies:
            raise InvalidInputError(f"{prior_path}: the prior names no hand; give one with --hand ANATOMY.json")
        anatomy = prior.anatomies[0]
    yield 1, steps, f"warping the prior onto {mesh_path}"
    warp = MeshWarp.fit(prior.mesh_vertices, prior.mesh_faces, vertices, faces, pairs)
    yield 2, steps, "retargeting the prior to the hand"
    adapted = prior.retargeted(anatomy).warped(warp)
    surface = ObjectSurface(vertices, faces, what=str(mesh_path))
    yield 3, steps, "synthesizing"
    result = yield from nested(iter_synthesize_grasp(adapted, anatomy, surface, settings), 3, steps)
    write_grasp(out_path, anatomy, result.segment_poses, result.metrics)
    yield steps, steps, f"written {out_path}"
    return result, anatomy


def cmd_grasp(args) -> int:
    from .grasp import GraspSettings

    settings = GraspSettings(seed=_int_at_least("--seed", 0)(args.seed),
                             samples=_int_at_least("--samples", 1)(args.samples),
                             levels=_int_at_least("--levels", 0)(args.levels))
    job = grasp_job(args.prior, args.mesh, args.correspondences, args.output, args.hand, settings)
    result, anatomy = drive(job, None if args.quiet else Progress("grasp", unit=None))
    m = result.metrics
    contacts = ", ".join(f"{name} {mm:.1f}" for name, mm in m.get("contact_mm", {}).items()) or "none"
    print(f"grasp -> {args.output} ({result.seconds:.2f} s synthesis, hand length "
          f"{1000 * anatomy.hand_length:.0f} mm)")
    print(f"max penetration {m['max_penetration_mm']:.2f} mm, penetration volume "
          f"{m['penetration_volume_cm3']:.3f} cm^3 ({m['voxel_mm']:g} mm voxels), anatomical violation "
          f"{m['anatomical_violation_deg']:.1f} deg")
    print(f"contact distance (mm) of the segments that touched in the prior: {contacts}")
    print(f"largest joint gap before snapping to the rig {1000 * float(result.gaps.max()):.1f} mm")
    return 0


def add_commands(sub) -> None:
    """Add ``grasp`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser(
        "grasp", help="synthesize a grasp of a new object from a hand pose prior",
        description="Warp a prior (hoi prior build) onto a target object by correspondence pairs, "
                    "retarget it to a hand and synthesize a grasp by belief propagation (thesis 5.5). "
                    "Writes shared/spec/grasp.md JSON in the target's frame.")
    p.add_argument("prior", metavar="PRIOR.npz", help="the prior file (hoi prior build)")
    p.add_argument("--mesh", required=True, metavar="TARGET.ply",
                   help="the target object's closed mesh (PLY, OBJ or STL; metres, object frame)")
    p.add_argument("--correspondences", required=True, metavar="PAIRS.json",
                   help="point pairs prior mesh -> target mesh (hoi.correspondences, shared/spec/grasp.md)")
    p.add_argument("--hand", metavar="ANATOMY.json",
                   help="the hand to grasp with (hoi anatomy, fit-anatomy); default: the prior's first hand")
    p.add_argument("--seed", default="0", metavar="S", help="seed of the local sampling (default 0)")
    p.add_argument("--samples", default="64", metavar="N", help="samples per segment and round (default 64)")
    p.add_argument("--levels", default="10", metavar="L", help="rounds of local sampling (default 10)")
    p.add_argument("-o", "--output", required=True, metavar="GRASP.json")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_grasp)
