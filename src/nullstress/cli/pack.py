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
    from ..packing.isotropic import NORMAL_LAWS   # the contact laws the isotropic route knows: one place
    p.add_argument("--normal", choices=list(NORMAL_LAWS), default="hooke",
                   help="normal contact law: hooke (default, f = k_n overlap; every route) or hertz (f = k_n "
                        "sqrt(overlap/d) overlap between two mean grains; --protocol isotropic --periodic-only "
                        "only, the Hertzian control of studies/jamming; no stiffness response)")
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
    p.add_argument("--sort-every", type=int, default=None, metavar="N",
                   help="sort the atoms in memory by position every N steps (LAMMPS atom_modify sort N); "
                        "default 0: never. 1000 makes one FIRE iteration of a large pack 1.3-1.6x cheaper, but the "
                        "pack differs from the unsorted one in round-off (another pack of the same ensemble) and "
                        "may need more iterations (2D, three seeds: 1.5-1.7x; docs/lammps.md); recorded in "
                        "/metadata sort_every")
    p.add_argument("--from-stiffness", type=float, default=None, metavar="KAPPA0",
                   help="stiffness continuation: pour at KAPPA0, then raise kappa x10 per step to --stiffness, "
                        "settling again after each step (e.g. --stiffness 1e6 --from-stiffness 1e4)")
    p.add_argument("--stages", choices=["final", "all"], default="final",
                   help="with --from-stiffness: final (default) writes the pack at --stiffness only; all also "
                        "writes the static pack of every earlier stage as FILE.kappa<K>.h5 (e.g. pack.kappa1e+04.h5, "
                        "pack.kappa1e+05.h5), each the pack that pour would be (with --np P on P ranks)")
    p.add_argument("--continue", dest="cont", default=None, metavar="FILE",
                   help="continue the stiffness continuation of FILE (a static frictionless pack written by "
                        "nullstress pack: a direct pour, or a FILE.kappa<K>.h5 stage of --stages all) to "
                        "--stiffness: load it and raise kappa x10 per step, settling again after each. The "
                        "protocol (dim, grains, seed, width, radii, sides, settle, ...) is FILE's: leave those "
                        "options out. Recorded as /metadata continued_from_stiffness and continued_from_file")
    p.add_argument("--resume", action="store_true",
                   help="with --stages all: if finished stage files of this same pour are there (an "
                        "interrupted or failed run keeps them), continue from the stiffest of them instead of "
                        "pouring again, replacing the interrupted run's log; without them, pour as usual. A run "
                        "stopped (Ctrl-C, SIGTERM) inside a FIRE minimisation, or out of its FIRE budget, also "
                        "keeps that stage so far as FILE.partial.kappa<K>.h5 (not static): --resume then resumes "
                        "its FIRE "
                        "(velocities and FIRE's step restart; recorded as /metadata fire_stop_kappa, "
                        "fire_stop_iterations)")
    p.add_argument("--np", type=positive_int, default=1, metavar="P", dest="nprocs",
                   help="MPI ranks (the mpich wheel's mpirun); default 1")
    p.add_argument("--dump", action="store_true",
                   help="also write FILE.atoms.dump, FILE.contacts.dump, FILE.walls.dump (LAMMPS dumps)")
    add_out(p)
    add_json(p)
    p.set_defaults(handler=run_pack)


def _progress_bar(max_steps):
    from tqdm import tqdm
    # a FIRE stage reports a thermo row every 1000 steps (engine.LogFollower): twice a second on a terminal,
    # every 30 s into a file (a campaign job's logs/pack.err keeps hours of a pour's progress, not megabytes)
    bar = tqdm(total=max_steps, unit="step", file=sys.stderr, dynamic_ncols=True, leave=False,
               desc="settling", mininterval=0.5 if sys.stderr.isatty() else 30.0)
    names = {1: "fall", 2: "viscous", 3: "static test"}

    def update(step, phase, ke, fm):
        bar.update(step - bar.n)
        bar.set_postfix_str(f"{names.get(phase, phase)}, max|f|/mg={fm:.1e}, KE/mgd={ke:.1e}", refresh=False)
    return bar, update


def stage_file(stem, kappa) -> Path:
    """``FILE.kappa<K>.h5`` of an earlier stage of a continuation written to ``FILE.h5`` (``--stages all``)."""
    return Path(f"{stem}.kappa{kappa:.0e}.h5")


def partial_file(stem, kappa) -> Path:
    """``FILE.partial.kappa<K>.h5``: the stage a stopped ``--stages all`` run was in, inside its FIRE
    minimisation (not static); ``--resume`` goes on from it."""
    return Path(f"{stem}.partial.kappa{kappa:.0e}.h5")


def partial_files(stem) -> list:
    """Every partial stage file of ``FILE`` on disk (normally at most one: a new one replaces the others)."""
    return sorted(Path(stem).parent.glob(Path(stem).name + ".partial.kappa*.h5"))


#: the protocol options of `pack` and their defaults: with --continue the protocol is the file's, so these
#: must be left at their defaults (or equal the file's)
PROTOCOL_DEFAULTS = {"dim": 2, "grains": 300, "friction": 0.0, "seed": 1, "width": None, "radii": "uniform:0.2",
                     "sides": "walls", "protocol": "bulk", "settle": "md", "from_stiffness": None,
                     "sort_every": None}


def continue_params(args, start):
    """The PourParams of ``--continue FILE``: FILE's protocol, raised to ``--stiffness``."""
    from ..errors import InputError
    from ..packing.pour import PourParams
    md = start.metadata
    if "param_kappa" not in md or md.get("lammps_script") != "lammps_inputs/pour.lmp":
        raise InputError(f"--continue {args.cont}: not a pack poured by nullstress pack (no pour metadata); "
                         f"expected a pack.h5 or FILE.kappa<K>.h5 written by nullstress pack")
    file_value = {"dim": md.get("dim"), "grains": md.get("grains"), "friction": md.get("friction"),
                  "seed": md.get("seed"), "width": md.get("width"), "radii": md.get("radii"),
                  "sides": md.get("sides"), "protocol": md.get("protocol"), "settle": md.get("settle"),
                  "sort_every": int(md.get("param_sort_every", 0))}
    for name, default in PROTOCOL_DEFAULTS.items():
        given = getattr(args, name)
        if given != default and given != file_value.get(name):
            flag = "--" + name.replace("_", "-")
            raise InputError(f"{flag} {given} with --continue: the protocol is {args.cont}'s "
                             f"({name} = {file_value.get(name, 'its own ladder')}); drop {flag}")
    kappa = float(md["stiffness"])
    if not args.stiffness > kappa * (1 + 1e-12):
        raise InputError(f"--continue {args.cont} is at kappa {kappa:g}: a continuation raises kappa, so "
                         f"expected --stiffness > {kappa:g} (got {args.stiffness:g})")
    return PourParams(dim=int(md["dim"]), grains=int(md["grains"]), friction=float(md["friction"]),
                      seed=int(md["seed"]), width=float(md["width"]), stiffness=args.stiffness,
                      radii=str(md["radii"]), sides=str(md["sides"]), protocol=str(md["protocol"]),
                      gravity=float(md["gravity"]), density=float(md["density"]),
                      restitution=float(md["restitution"]), ftol=float(md["ftol"]), ketol=float(md["ketol"]),
                      max_steps=args.max_steps, settle=str(md["settle"]),
                      from_stiffness=float(md.get("from_stiffness", kappa)),
                      continuation_factor=float(md["param_cont_factor"]),
                      fire_switch=float(md["param_fire_switch"]),
                      sort_every=int(md.get("param_sort_every", 0)),
                      **({} if args.fire_maxiter is None else {"fire_maxiter": args.fire_maxiter})).validated()


def run_pack(args):
    from .. import io
    from ..errors import InputError, Terminated
    from ..packing.pour import PourParams, continuation_start, pour, stiffness_ladder
    from .info import network_summary
    stem = Path(args.out).with_suffix("")
    dumps = [f"{stem}.{k}.dump" for k in ("atoms", "contacts", "walls")] if args.dump else []
    start = start_path = None
    if args.cont is not None:
        if args.resume:
            raise InputError("--resume continues from this pour's own stage files, --continue from a given "
                             "file: give one of them")
        if args.protocol != "bulk":
            raise InputError(f"--continue raises the stiffness of a bulk pour; --protocol {args.protocol} "
                             f"cannot be continued: drop --protocol")
        start_path = Path(args.cont)
        start = io.read_network(start_path)
        params = continue_params(args, start)
    else:
        params = PourParams(dim=args.dim, grains=args.grains, friction=args.friction, seed=args.seed,
                            width=args.width, stiffness=args.stiffness, radii=args.radii, sides=args.sides,
                            protocol="bulk" if args.protocol == "isotropic" else args.protocol,
                            max_steps=args.max_steps, settle=args.settle,
                            from_stiffness=args.from_stiffness, sort_every=args.sort_every or 0,
                            **({} if args.fire_maxiter is None else {"fire_maxiter": args.fire_maxiter})).validated()
    ladder = stiffness_ladder(params)
    staged = []
    if args.resume and args.stages != "all":
        raise InputError("--resume continues from the stage files of --stages all: add --stages all "
                         "--from-stiffness KAPPA0, or drop --resume")
    if args.stages == "all":
        if params.from_stiffness is None:
            raise InputError("--stages all keeps the earlier stages of a stiffness continuation: give "
                             "--from-stiffness KAPPA0 (or use --stages final)")
        ks = ladder[:-1]
        if start is not None:   # the stages after FILE's
            k0 = float(start.metadata["stiffness"])
            ks = [k for k in ks if k > k0 * (1 + 1e-12)]
        staged = [stage_file(stem, k) for k in ks]
        done = [k for k in ks if stage_file(stem, k).exists()]          # finished stages, by kappa
        parts = [k for k in ladder if partial_file(stem, k).exists()]   # a stage stopped inside its FIRE
        if (done or parts) and args.resume and not args.overwrite:
            later = [k for k in parts if not done or k > done[-1] * (1 + 1e-12)]
            if later:   # stopped inside the FIRE of a stage after the stiffest finished one: resume that FIRE
                k_from, start_path = later[-1], partial_file(stem, later[-1])
                staged = [stage_file(stem, k) for k in ks if k >= k_from * (1 - 1e-12)]
            else:       # the stiffest finished stage of the interrupted run
                k_from, start_path = done[-1], stage_file(stem, done[-1])
                staged = [stage_file(stem, k) for k in ks if k > k_from * (1 + 1e-12)]
            start = io.read_network(start_path)
        elif (done or parts) and not args.overwrite:
            last = stage_file(stem, done[-1]) if done else partial_file(stem, parts[-1])
            raise InputError(f"{last} exists (a stage of an earlier run): pass --resume to continue from it, "
                             f"or --overwrite to pour again")
    if start is not None:   # is it a stage of this pour? (one line naming the file, before LAMMPS starts)
        continuation_start(params, start, name=str(start_path))
    # fail before spending LAMMPS time: the network, its LAMMPS log, the dumps and the stage files all
    # respect --overwrite (--resume replaces the interrupted run's log and dumps)
    out = check_outputs([args.out, *staged], args.overwrite)
    check_outputs([stem.with_suffix(".log"), *dumps], args.overwrite or args.resume)
    if args.protocol == "isotropic" and (args.friction != 0 or args.nprocs != 1):
        from ..errors import InputError
        raise InputError("--protocol isotropic makes frictionless packs (periodic sides) on one rank: "
                         "drop --friction and --np")
    if args.sort_every and args.protocol == "isotropic":
        from ..errors import InputError
        raise InputError("--sort-every applies to the pours under gravity (--protocol bulk or rain); "
                         "lammps_inputs/isotropic.lmp never sorts: drop --sort-every")
    if args.periodic_only and args.protocol != "isotropic":
        from ..errors import InputError
        raise InputError("--periodic-only applies to --protocol isotropic: add --protocol isotropic or drop it")
    if args.normal != "hooke" and not args.periodic_only:
        from ..errors import InputError
        raise InputError(f"--normal {args.normal} applies to --protocol isotropic --periodic-only (every other "
                         f"route is hooke): add both or drop --normal")
    if args.fire_maxiter is not None and params.settle != "fire":   # with --continue, the settle is FILE's
        from ..errors import InputError
        raise InputError("--fire-maxiter is the iteration budget of --settle fire: add --settle fire (or "
                         "--continue a pack made with it) or drop it")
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
                            progress=update, periodic_only=args.periodic_only, normal=args.normal)
        elif params.protocol == "rain":
            from ..packing.rain import from_pour_params, rain
            net = rain(from_pour_params(params, batch=args.batch, freeze=args.freeze),
                       log=stem.with_suffix(".log"), progress=update, nprocs=args.nprocs,
                       dumps=str(stem) if args.dump else None)
        else:
            def mark(network):
                if start_path is None:
                    return network
                return network.replace(metadata={**network.metadata, "continued_from_file": str(start_path)})

            def keep(kappa, network):   # a continuation's earlier packs, written as they come (on several
                # ranks when LAMMPS ends or is stopped: until then they are in its dumps)
                io.write_network(stage_file(stem, kappa), mark(network), overwrite=args.overwrite)
                partial_file(stem, kappa).unlink(missing_ok=True)   # that stage stopped earlier is now done

            def keep_partial(kappa, network):   # stopped inside a FIRE: the stage so far replaces any older one
                f = partial_file(stem, kappa)
                io.write_network(f, mark(network), overwrite=True)
                for old in partial_files(stem):
                    if old != f:
                        old.unlink(missing_ok=True)
            if args.stages == "all" and args.overwrite:   # an earlier run's partial stage is not this run's
                for old in partial_files(stem):
                    old.unlink()
            net = mark(pour(params, log=stem.with_suffix(".log"), progress=update, nprocs=args.nprocs,
                            dumps=str(stem) if args.dump else None, stage_networks=keep if staged else None,
                            start=start, partial_network=keep_partial if args.stages == "all" else None))
    except (KeyboardInterrupt, Terminated):
        # an interrupted run keeps no partial output of its own: its log and dumps would block the re-run
        # without --overwrite. Finished stage files are whole static packs (written atomically), and so is the
        # stage a stop ended inside its FIRE (FILE.partial.kappa<K>.h5, not static): they
        # stay, and --resume continues from them
        for side in (stem.with_suffix(".log"), *dumps):
            Path(side).unlink(missing_ok=True)
        _say_kept(staged, args)
        raise
    except Exception:
        _say_kept(staged, args)   # a failed continuation keeps its finished stages and its log (why it failed)
        raise
    finally:
        bar.close()
    io.write_network(out, net, overwrite=args.overwrite)
    if args.stages == "all" and args.protocol == "bulk":   # the pour is whole: a stopped stage of it is done
        for old in partial_files(stem):
            old.unlink()
    s = network_summary(out)
    s["log"] = str(stem.with_suffix(".log"))
    if args.dump:
        s["dumps"] = [f"{stem}.atoms.dump", f"{stem}.contacts.dump", f"{stem}.walls.dump"]
    if staged:
        s["stage_files"] = [str(f) for f in staged]
    if start_path is not None:
        s["continued_from"] = str(start_path)
    emit(s, args.json, title=f"nullstress pack -> {out}")
    return 0


def _say_kept(staged, args):
    kept = [str(f) for f in staged if Path(f).exists()]
    part = partial_files(Path(args.out).with_suffix("")) if args.stages == "all" else []
    if kept:
        print(f"nullstress pack: kept the finished stages {', '.join(kept)}; the same command with --resume "
              f"continues from the last", file=sys.stderr)
    if part:
        print(f"nullstress pack: kept the stage stopped inside its FIRE minimisation, {', '.join(map(str, part))} "
              f"(not static); the same command with --resume goes on from it", file=sys.stderr)
