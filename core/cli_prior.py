"""``hoi prior`` subcommands (thesis 5.2-5.3): build an object-dependent hand pose prior, show one.

``hoi prior build TRACK.mcap... --mesh MESH.ply -o PRIOR.npz [--frames A:B] [--sigma-factor 10]``
``hoi prior info PRIOR.npz``
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import FileFormatError, InvalidInputError


def cmd_build(args) -> int:
    from .cli_tracking import parse_frames
    from .prior import iter_build_prior
    from .scanning import read_mesh

    if not args.output.lower().endswith(".npz"):
        raise InvalidInputError(f"{args.output}: choose a .npz file name for the prior")
    for path in args.recordings:
        if not Path(path).is_file():
            raise FileFormatError(f"{path}: recording not found")
    mesh = None
    if args.mesh:
        mesh = read_mesh(args.mesh)
    frames = parse_frames(args.frames) if args.frames else None
    if args.sigma_factor is not None and not (np.isfinite(args.sigma_factor) and args.sigma_factor > 0):
        raise InvalidInputError(f"--sigma-factor {args.sigma_factor}: expected a positive number")
    options = {} if args.sigma_factor is None else {"sigma_factor": args.sigma_factor}
    if args.contact_threshold is not None:
        if not (np.isfinite(args.contact_threshold) and args.contact_threshold > 0):
            raise InvalidInputError(f"--contact-threshold {args.contact_threshold}: expected a positive number of mm")
        options["contact_threshold"] = args.contact_threshold / 1000.0
    job = iter_build_prior(args.recordings, mesh=mesh, frames=frames, object_paths=args.object, **options)
    while True:
        try:
            step, total, label = next(job)
        except StopIteration as stop:
            prior = stop.value
            break
        if not args.quiet:
            print(f"[{step}/{total}] {label}", flush=True)
    prior.save(args.output)
    print(f"{len(prior.samples)} samples of {len(prior.sequence_names)} sequences, sigma "
          f"{1e3 * prior.sigma.min():.1f}-{1e3 * prior.sigma.max():.1f} mm -> {args.output}")
    return 0


def cmd_info(args) -> int:
    from .handmodel import SEGMENT_NAMES
    from .prior import HandPrior

    prior = HandPrior.load(args.prior)
    counts = prior.samples_per_sequence()
    print(f"{args.prior}: {len(prior.samples)} samples of {len(prior.sequence_names)} sequences; "
          f"object mesh {len(prior.mesh_vertices)} vertices, {len(prior.mesh_faces)} triangles; "
          f"rotation scale {1e3 * prior.rotation_scale:.0f} mm per radian")
    if prior.anatomy is not None:
        print(f"  retargeted to one hand (hand length {1e3 * prior.anatomy.hand_length:.1f} mm)")
    print(f"  {'sequence':40s}{'samples':>8s}{'weight':>8s}{'hand mm':>9s}")
    for k, name in enumerate(prior.sequence_names):
        weight = prior.weights[prior.sequence_index == k].sum()
        print(f"  {name:40s}{counts[k]:8d}{weight:8.3f}{1e3 * prior.anatomies[k].hand_length:9.1f}")
    print(f"  {'segment':12s}{'sigma mm':>9s}{'contacts':>9s}{'sigma_c mm':>11s}")
    for s, name in enumerate(SEGMENT_NAMES):
        sc = prior.contact_sigma[s]
        print(f"  {name:12s}{1e3 * prior.sigma[s]:9.1f}{len(prior.contacts[s]):9d}"
              f"{'-' if not np.isfinite(sc) else f'{1e3 * sc:.1f}':>11s}")
    return 0


def add_commands(sub) -> None:
    """Add ``hoi prior build`` and ``hoi prior info`` to the ``hoi`` parser's subparsers."""
    p = sub.add_parser("prior", help="object-dependent hand pose prior (thesis 5.2-5.3)",
                       description="Build or show an object-dependent hand pose prior: the tracked "
                                   "hand's segment poses in the object's frame over the frames it "
                                   "firmly holds the object, a Parzen estimate per segment (eq. 5.2) "
                                   "and the contact points on the object.")
    cmds = p.add_subparsers(dest="prior_command", metavar="ACTION")
    cmds.required = True
    b = cmds.add_parser("build", help="build a prior from tracked recordings",
                        description="Each recording needs /hand/segments ('hoi track') and /object/pose "
                                    "(ground truth, or the result of 'hoi track-object' given with --object); the hand's "
                                    "anatomy comes from "
                                    "its hand_anatomy.json attachment or is fitted to the first frame's "
                                    "/hand/keypoints. The firmly held frames are found from the hand's "
                                    "and the object's velocities (thesis 5.3, figure 5.8) unless --frames "
                                    "gives them.")
    b.add_argument("recordings", nargs="+", metavar="TRACK.mcap")
    b.add_argument("--mesh", metavar="MESH.ply",
                   help="the object's mesh (object frame, metres); default each recording's object.ply")
    b.add_argument("--object", action="append", metavar="OBJECT.mcap",
                   help="the object's poses ('hoi track-object' result) for a hand recording without "
                        "/object/pose; once per TRACK.mcap, in the same order")
    b.add_argument("-o", "--output", metavar="PRIOR.npz", required=True)
    b.add_argument("--frames", metavar="A:B", help="use frames A to B-1 of every recording (default: "
                                                   "the firmly held frames)")
    b.add_argument("--sigma-factor", type=float, default=None,
                   help="factor on the maximum nearest-neighbour distance (default 10, as the thesis)")
    b.add_argument("--contact-threshold", type=float, default=None, metavar="MM",
                   help="distance of a contact point from a segment's surface (default 3 mm)")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    b.set_defaults(func=cmd_build)
    i = cmds.add_parser("info", help="show a prior's sequences, samples, kernel widths and contacts")
    i.add_argument("prior", metavar="PRIOR.npz")
    i.set_defaults(func=cmd_info)
