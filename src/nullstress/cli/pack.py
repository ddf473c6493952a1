"""``nullstress pack``: pour a static pack in LAMMPS."""
from __future__ import annotations

import sys
from pathlib import Path

from ._common import add_json, add_out, check_outputs, emit, finite, positive, positive_int, seed

ORDER = 10


def register(sub):
    p = sub.add_parser(
        "pack", help="pour grains under gravity in LAMMPS and settle them to a static pack",
        description="Pour disks (2D) or spheres (3D) onto a flat floor in LAMMPS (lammps_inputs/pour.lmp), "
                    "settle until max |net force| < 1e-6 m g and KE per grain < 1e-10 m g d, and write the "
                    "contact network (docs/format.md). The LAMMPS log goes to FILE.log beside the output.")
    p.add_argument("--dim", type=int, default=2, help="2 (disks) or 3 (spheres); default 2")
    p.add_argument("--grains", type=int, default=300, metavar="N", help="number of grains; default 300")
    p.add_argument("--friction", type=finite, default=0.0, metavar="MU",
                   help="Coulomb coefficient mu; 0 (default): frictionless, no tangential force")
    p.add_argument("--seed", type=seed, default=1, metavar="S", help="random seed; default 1")
    p.add_argument("--width", type=positive, default=None, metavar="W",
                   help="channel width in mean diameters; default 20 (2D) or 8 (3D)")
    p.add_argument("--stiffness", type=finite, default=1e4, metavar="KAPPA",
                   help="kappa = k_n d / (m g); default 1e4")
    p.add_argument("--radii", default="uniform:0.2", metavar="SPEC",
                   help="uniform:W (diameters 1-W..1+W, default uniform:0.2), bidisperse:R (ratio R, e.g. 1.4) "
                        "or mono")
    p.add_argument("--sides", choices=["walls", "periodic"], default="walls",
                   help="flat side walls (default) or periodic sides")
    p.add_argument("--protocol", choices=["bulk", "rain", "isotropic"], default="bulk",
                   help="bulk (default): pour the whole cloud at once; rain: physical sequential deposition, "
                        "a batch of grains at a time onto a nearly static pile (lammps_inputs/rain.lmp); "
                        "isotropic: frictionless, compressed without gravity in a periodic box (fix deform) to "
                        "--pressure, then given a floor and loaded by gravity (lammps_inputs/isotropic.lmp)")
    p.add_argument("--pressure", type=positive, default=10.0, metavar="P",
                   help="isotropic: target pressure of the compression, m g / d; default 10")
    p.add_argument("--periodic-only", action="store_true",
                   help="isotropic: stop after the compression and write the fully periodic, gravity-free, "
                        "force-balanced pack (FIRE at constant box) instead of loading it on a floor")
    p.add_argument("--batch", type=positive_int, default=20, metavar="B", help="rain: grains per batch; default 20")
    p.add_argument("--freeze", type=positive, default=10.0, metavar="D",
                   help="rain: freeze grains deeper than D diameters below the top while raining; default 10")
    p.add_argument("--max-steps", type=int, default=None, metavar="STEPS",
                   help="settle step budget; default 1e6 x max(1, sqrt(kappa / 1e4)) (the time step shrinks "
                        "as 1/sqrt(kappa))")
    p.add_argument("--settle", choices=["md", "fire"], default="md",
                   help="md (default): damped dynamics to rest; fire: the same fall for half its length, then "
                        "FIRE energy minimisation (frictionless packs only), checked with the full force field")
    p.add_argument("--fire-maxiter", type=positive_int, default=None, metavar="N",
                   help="fire: iteration budget of each FIRE minimisation (one per stiffness stage); default "
                        "500000. A pack that misses the static criterion within it is refused")
    p.add_argument("--from-stiffness", type=float, default=None, metavar="KAPPA0",
                   help="stiffness continuation: pour at KAPPA0, then raise kappa x10 per step to --stiffness, "
                        "settling again after each step (e.g. --stiffness 1e6 --from-stiffness 1e4)")
    p.add_argument("--stages", choices=["final", "all"], default="final",
                   help="with --from-stiffness: final (default) writes the pack at --stiffness only; all also "
                        "writes the static pack of every earlier stage as FILE.kappa<K>.h5 (e.g. pack.kappa1e+04.h5, "
                        "pack.kappa1e+05.h5), each the pack that pour would be (with --np P on P ranks)")
    p.add_argument("--np", type=positive_int, default=1, metavar="P", dest="nprocs",
                   help="MPI ranks (the mpich wheel's mpirun); default 1")
    p.add_argument("--dump", action="store_true",
                   help="also write FILE.atoms.dump, FILE.contacts.dump, FILE.walls.dump (LAMMPS dumps)")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run_pack)


def _progress_bar(max_steps):
    from tqdm import tqdm
    bar = tqdm(total=max_steps, unit="step", file=sys.stderr, dynamic_ncols=True, leave=False,
               desc="settling", mininterval=0.5)
    names = {1: "fall", 2: "viscous", 3: "static test"}

    def update(step, phase, ke, fm):
        bar.update(step - bar.n)
        bar.set_postfix_str(f"{names.get(phase, phase)}, max|f|/mg={fm:.1e}, KE/mgd={ke:.1e}", refresh=False)
    return bar, update


def stage_file(stem, kappa) -> Path:
    """``FILE.kappa<K>.h5`` of an earlier stage of a continuation written to ``FILE.h5`` (``--stages all``)."""
    return Path(f"{stem}.kappa{kappa:.0e}.h5")


def run_pack(args):
    from .. import io
    from ..errors import Terminated
    from ..packing.pour import PourParams, pour, stiffness_ladder
    from .info import network_summary
    stem = Path(args.out).with_suffix("")
    dumps = [f"{stem}.{k}.dump" for k in ("atoms", "contacts", "walls")] if args.dump else []
    params = PourParams(dim=args.dim, grains=args.grains, friction=args.friction, seed=args.seed,
                        width=args.width, stiffness=args.stiffness, radii=args.radii, sides=args.sides,
                        protocol="bulk" if args.protocol == "isotropic" else args.protocol,
                        max_steps=args.max_steps, settle=args.settle,
                        from_stiffness=args.from_stiffness,
                        **({} if args.fire_maxiter is None else {"fire_maxiter": args.fire_maxiter})).validated()
    staged = []
    if args.stages == "all":
        from ..errors import InputError
        if args.from_stiffness is None:
            raise InputError("--stages all keeps the earlier stages of a stiffness continuation: give "
                             "--from-stiffness KAPPA0 (or use --stages final)")
        staged = [stage_file(stem, k) for k in stiffness_ladder(params)[:-1]]
    # fail before spending LAMMPS time: the network, its LAMMPS log, the dumps and the stage files all
    # respect --overwrite
    out = check_outputs([args.out, stem.with_suffix(".log"), *dumps, *staged], args.overwrite)
    if args.protocol == "isotropic" and (args.friction != 0 or args.nprocs != 1):
        from ..errors import InputError
        raise InputError("--protocol isotropic makes frictionless packs (periodic sides) on one rank: "
                         "drop --friction and --np")
    if args.periodic_only and args.protocol != "isotropic":
        from ..errors import InputError
        raise InputError("--periodic-only applies to --protocol isotropic: add --protocol isotropic or drop it")
    if args.fire_maxiter is not None and args.settle != "fire":
        from ..errors import InputError
        raise InputError("--fire-maxiter is the iteration budget of --settle fire: add --settle fire or drop it")
    if args.protocol != "bulk" and (args.settle != "md" or args.from_stiffness is not None):
        from ..errors import InputError
        raise InputError(f"--settle fire and --from-stiffness apply to --protocol bulk; --protocol "
                         f"{args.protocol} settles by damped dynamics: drop --settle / --from-stiffness")
    bar, update = _progress_bar(params.max_steps)
    try:
        if args.protocol == "isotropic":
            from ..packing.isotropic import isotropic
            net = isotropic(dim=params.dim, grains=params.grains, seed=params.seed, stiffness=params.stiffness,
                            pressure=args.pressure, radii=params.radii, log=stem.with_suffix(".log"),
                            progress=update, periodic_only=args.periodic_only)
        elif params.protocol == "rain":
            from ..packing.rain import from_pour_params, rain
            net = rain(from_pour_params(params, batch=args.batch, freeze=args.freeze),
                       log=stem.with_suffix(".log"), progress=update, nprocs=args.nprocs,
                       dumps=str(stem) if args.dump else None)
        else:
            def keep(kappa, network):   # written as they come: a continuation's earlier packs
                io.write_network(stage_file(stem, kappa), network, overwrite=args.overwrite)
            net = pour(params, log=stem.with_suffix(".log"), progress=update, nprocs=args.nprocs,
                       dumps=str(stem) if args.dump else None, stage_networks=keep if staged else None)
    except (KeyboardInterrupt, Terminated):
        # an interrupted run keeps nothing: its partial log and dumps would block the re-run without --overwrite
        for side in (stem.with_suffix(".log"), *dumps, *staged):
            Path(side).unlink(missing_ok=True)
        raise
    except Exception:
        for side in staged:   # a failed continuation leaves no stage files (its log says why it failed)
            Path(side).unlink(missing_ok=True)
        raise
    finally:
        bar.close()
    io.write_network(out, net, overwrite=args.overwrite)
    s = network_summary(out)
    s["log"] = str(stem.with_suffix(".log"))
    if args.dump:
        s["dumps"] = [f"{stem}.atoms.dump", f"{stem}.contacts.dump", f"{stem}.walls.dump"]
    if staged:
        s["stage_files"] = [str(f) for f in staged]
    emit(s, args.json, title=f"nullstress pack -> {out}")
    return 0
