"""The main job: frictionless against frictional packs, side by side with every prediction (paper §6.4).

``nullstress compare`` with no arguments runs the built-in default:

* 2D LAMMPS packs of 1000 polydisperse disks, periodic width 40, kappa = 1e4, mu = 0 and mu = 0.5, 3 seeds;
* on each pack, a perturbation ensemble: vertical pushes on sources at height h = 10 above the floor, the
  response from the prestressed stiffness matrix (one factorisation per pack), checked against LAMMPS's own
  ``fix addforce`` re-settle on one source per friction;
* the isostatic solver (counting, the §4 Green function on the §6.1 "lowest" support graph) and the mean-field
  prediction (``λ`` from the geometric tensor, cone at ``±√λ h``) on the same packs;
* a report folder: ``summary.md``, ``summary.json``, the pack files, response files, response profiles beside
  the references, and a force-network picture of each pack.

The work is split in three steps, each a function: :func:`measure_pack` (everything measured on one pack),
:func:`aggregate` (means over seeds with :func:`nullstress.stats.mean_sem`; the pooled profile of every source
of every seed through :func:`nullstress.response.pool`) and the rendering (:func:`render_markdown`,
:func:`render_figures`). The profile metrics are those registered in
:data:`nullstress.response.PROFILE_METRICS`. Packs run in parallel worker processes (one LAMMPS instance each);
everything else is numpy/scipy.
"""
from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .stats import Estimate, mean_sem

__all__ = ["CompareConfig", "PackMeasurement", "compare", "measure_pack", "aggregate", "render_markdown",
           "render_figures", "check_output"]


def _table_metrics():
    from .response import PROFILE_METRICS
    return [k for k, m in PROFILE_METRICS.items() if m.table]


def _finite(x):
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


@dataclass
class CompareConfig:
    """Parameters of the comparison (defaults: the built-in main job)."""

    dim: int = 2
    grains: int = 1000
    width: float = 40.0
    frictions: tuple = (0.0, 0.5)
    seeds: tuple = (1, 2, 3)
    stiffness: float = 1e4
    sources: int = 24
    height: float = 10.0
    eps: float = 1e-2
    lammps_check: int = 1
    parallel: int = 2

    def validated(self):
        """Check every parameter (before any work is done); returns ``self``."""
        if self.dim not in (2, 3):
            raise InputError(f"--dim {self.dim}: expected 2 or 3")
        if not isinstance(self.grains, (int, np.integer)) or self.grains < 1:
            raise InputError(f"--grains {self.grains}: expected a whole number of grains >= 1")
        if not self.frictions or any(not (_finite(m) and m >= 0) for m in self.frictions):
            raise InputError(f"--frictions {self.frictions}: expected one or more finite mu >= 0")
        if not self.seeds or any(not isinstance(s, (int, np.integer)) or not 0 <= s < 2**31 for s in self.seeds):
            raise InputError(f"--seeds {self.seeds}: expected one or more whole seeds in 0 .. 2^31 - 1")
        if not (_finite(self.stiffness) and self.stiffness > 0):
            raise InputError(f"--stiffness {self.stiffness}: expected kappa = k_n d/(m g) > 0")
        if not isinstance(self.sources, (int, np.integer)) or self.sources < 1:
            raise InputError(f"--sources {self.sources}: expected >= 1")
        if not (_finite(self.height) and self.height > 0):
            raise InputError(f"--height {self.height}: expected a finite source height > 0 (mean diameters)")
        if not (_finite(self.width) and self.width > 0):
            raise InputError(f"--width {self.width}: expected a finite periodic width > 0 (mean diameters)")
        if self.width < 3 * self.height:
            raise InputError(f"--width {self.width} is under 3 x --height {self.height}: the response would "
                             f"wrap around the periodic box; use a width of at least 4-5 h")
        if not (_finite(self.eps) and self.eps > 0):
            raise InputError(f"--force {self.eps}: expected a finite push > 0 in units of the source's weight "
                             f"(e.g. 0.01)")
        if not isinstance(self.lammps_check, (int, np.integer)) or not 0 <= self.lammps_check <= self.sources:
            raise InputError(f"--lammps-check {self.lammps_check}: expected a whole number of sources from 0 "
                             f"(no LAMMPS check) to --sources ({self.sources})")
        if not isinstance(self.parallel, (int, np.integer)) or self.parallel < 1:
            raise InputError(f"--parallel {self.parallel}: expected >= 1 packs poured at once")
        return self


def check_output(out, overwrite=False) -> Path:
    """Refuse an unusable report folder before any work: a file, a missing parent, an old report."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} is a file: the report is a folder; choose another --out")
    if not out.parent.exists():
        raise InputError(f"folder {out.parent} does not exist: create it or choose another --out")
    if (out / "summary.md").exists() and not overwrite:
        raise InputError(f"{out} already holds a report: pass --overwrite to replace it, or choose another --out")
    probe = out if out.exists() else out.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"folder {probe} is not writable: choose another --out")
    return out


# ---------------------------------------------------------------------------------------------- packs
def _pack_job(args):
    """Worker: pour one pack and write it (runs in its own process, with its own LAMMPS)."""
    params, path, log = args
    from . import io
    from .packing.pour import PourParams, pour
    t0 = time.perf_counter()
    net = pour(PourParams(**params), log=log)
    io.write_network(path, net, overwrite=True)
    return str(path), time.perf_counter() - t0


def _pour_packs(out, cfg, overwrite, progress):
    """Pour the packs that are not there yet, in parallel; ``[(mu, seed, path)]`` and seconds per pack."""
    from tqdm import tqdm
    jobs, todo = [], []
    for mu in cfg.frictions:
        for seed in cfg.seeds:
            params = {"dim": cfg.dim, "grains": cfg.grains, "friction": float(mu), "seed": int(seed),
                      "width": cfg.width, "stiffness": cfg.stiffness, "sides": "periodic"}
            path = out / "packs" / f"mu{mu:g}_seed{seed}.h5"
            jobs.append((mu, seed, path))
            if overwrite or not path.exists():
                todo.append((params, path, str(path.with_suffix(".log"))))
    pack_time = {}
    if todo:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=max(1, min(cfg.parallel, len(todo))), mp_context=ctx) as pool:
            futs = [pool.submit(_pack_job, t) for t in todo]
            for fut in tqdm(cf.as_completed(futs), total=len(futs), desc="LAMMPS packs", unit="pack",
                            disable=not progress):
                path, secs = fut.result()
                pack_time[path] = secs
    return jobs, pack_time


# ---------------------------------------------------------------------------------------------- one pack
@dataclass
class PackMeasurement:
    """Everything measured on one pack: the table row, the response ensembles, the LAMMPS checks."""

    friction: float
    seed: int
    network: object
    row: dict
    ensemble: object
    green: object = None
    tree: dict = field(default_factory=dict)
    lammps_checks: list = field(default_factory=list)


def measure_pack(net, cfg: CompareConfig, friction: float, seed: int, *, lammps_check: bool = False,
                 log=None) -> PackMeasurement:
    """Counting, the support graph and ``λ``, the response ensemble and (``lammps_check``) LAMMPS's own
    ``fix addforce`` response on ``cfg.lammps_check`` sources, on one pack."""
    from . import isostatic, response
    cnt = net.counts()
    bulk = net.bulk_stats()
    sup = isostatic.support_graph(net, rule="lowest")
    try:
        lam_geom = response.meanfield_lambda(net, sup)
    except Exception:  # noqa: BLE001 - reported as n/a
        lam_geom = float("nan")
    loops = isostatic.loop_statistics(net, sup)
    summ, tree, ens, gens = response.respond(net, n_sources=cfg.sources, eps=cfg.eps, height=cfg.height,
                                              method="stiffness", seed=int(seed), green=(friction == 0),
                                              bin_width=max(0.1, 2.0 / cfg.height))
    m = ens.metrics
    tm = _table_metrics()
    nan = float("nan")
    row = {"friction": friction, "seed": seed, "grains": net.n_free, "Z": cnt["Z_with_walls"],
           "Z_bulk": bulk["Z_bulk"], "excess_per_grain": cnt["excess_per_grain"],
           "packing_fraction": bulk["packing_fraction"], "max_residual_mg": net.max_residual(),
           "lambda_geometry": lam_geom, "loop_fraction": loops.get("fraction_on_loops", nan),
           **{k: m[k]["value"] for k in tm},
           "floor_abs_sum": m["floor_abs_sum"]["value"], "floor_sum": m["floor_sum"]["value"],
           **{f"green_{k}": (gens.metrics[k]["value"] if gens else nan) for k in tm + ["floor_abs_sum"]},
           "verdict": _verdict(m), "note": summ.get("note", "")}
    checks = []
    if lammps_check and cfg.lammps_check:
        src = response.choose_sources(net, cfg.lammps_check, height=cfg.height, seed=int(seed))
        # A pack loaded from its file has lost LAMMPS's tangential-spring history, so LAMMPS re-settles
        # it into a slightly different static state (``base``); the stiffness response is taken about that
        # same state, so that the check compares the two methods and not two states.
        sim, base = response.lammps_session(net, log=log)
        with sim:
            lam_resp = response.lammps_responses(sim, base, src, cfg.eps)
        stiff = response.stiffness_responses(base, src, cfg.eps)
        for a, b in zip(stiff, lam_resp):
            da, db = np.asarray(a.floor_loads), np.asarray(b.floor_loads)
            rel = float(np.abs(da - db).sum() / max(np.abs(db).sum(), 1e-300))
            checks.append({"friction": friction, "seed": seed, "source": int(a.source),
                           "stiffness_vs_lammps_rel": rel, "lammps_linearity": float(b.linearity),
                           "contacts_changed": int(b.contacts_changed)})
    return PackMeasurement(friction, seed, net, row, ens, gens, tree, checks)


def _verdict(m):
    """Null-stress (two peaks on a cone), elastic (one broad peak), or neither, from the floor profile.

    A response whose floor loads mostly cancel (``Σ|p| > 2 |Σp|``: strong mixed signs, the near-isostatic
    frictionless case) has no well-defined peak shape and is called so.
    """
    tp = m["two_peak_index"]["value"]
    if m["floor_abs_sum"]["value"] > 2 * abs(m["floor_sum"]["value"]):
        return f"mixed-sign response (sum of abs loads = {m['floor_abs_sum']['value']:.2g} F)"
    pk = m["peaks_over_h"]["value"]
    tp_err = m["two_peak_index"]["sem"]
    if not np.isfinite(tp):
        return "undetermined"
    err = tp_err if np.isfinite(tp_err) else 0.0
    if pk > 0.15 and tp + 2 * err < 0.9:
        return "two peaks (light cone)"
    return "one broad peak (elastic-like)"


# ---------------------------------------------------------------------------------------------- aggregate
def _seed_keys():
    tm = _table_metrics()
    return (["Z", "Z_bulk", "excess_per_grain", "packing_fraction", "lambda_geometry"] + tm + ["floor_abs_sum"]
            + [f"green_{k}" for k in tm + ["floor_abs_sum"]] + ["max_residual_mg"])


def aggregate(cfg: CompareConfig, measurements) -> list:
    """One row per friction: means ± standard errors over seeds of every per-pack number, and the profile
    metrics of the pooled ensemble (every source of every seed) with bootstrap errors over sources."""
    from .response import PROFILE_METRICS, pool
    table = []
    for mu in cfg.frictions:
        ms = [p for p in measurements if p.friction == mu]
        agg = {"friction": mu, "packs": len(ms)}
        for k in _seed_keys():
            e = mean_sem([p.row[k] for p in ms])
            agg[k], agg[k + "_sem"] = e.value, e.sem
        pooled = pool([p.ensemble for p in ms])
        pm = pooled.metrics
        for k in list(PROFILE_METRICS) + ["floor_abs_sum"]:
            agg[f"pooled_{k}"], agg[f"pooled_{k}_sem"] = pm[k]["value"], pm[k]["sem"]
        agg["sources"] = int(len(pooled.floor))
        agg["verdict"] = _verdict(pm)
        table.append(agg)
    return table


def light_cone_heights(cfg: CompareConfig, networks) -> tuple:
    """The source heights of the light-cone rules that fit these packs: 2, 4, 8, ... d with the periodic
    width at least 5 h (studies/light_cone's rule) and at least 3 d of pack above the source."""
    top = min(float(n.positions[:, -1].max() - n.positions[:, -1].min()) / n.mean_diameter for n in networks)
    hs, h = [], 2.0
    while 5 * h <= cfg.width and h + 3.0 <= top:
        hs.append(h)
        h *= 2
    return tuple(hs)


def light_cone_verdict(cfg: CompareConfig, networks) -> dict:
    """The light-cone verdict of ``studies/light_cone`` (rules R1-R3 of :mod:`nullstress.lightcone`: cone
    position, width and peak-height exponents with depth; bootstrap over packs) on these packs, or why not."""
    from . import lightcone
    if cfg.dim != 2:
        return {"verdict": "n/a", "summary": "light-cone rules: 2D packs only (the 3D ring is in studies/light_cone)"}
    hs = light_cone_heights(cfg, networks)
    if len(hs) < 3 or len(networks) < 2:
        return {"verdict": "n/a", "summary": f"light-cone rules need >= 3 source heights (here {list(hs)}: "
                                             f"width >= 5 h) and >= 2 packs (here {len(networks)})"}
    return lightcone.compare_verdict(networks, heights=hs, sources=min(cfg.sources, 16), n_boot=200)


# ---------------------------------------------------------------------------------------------- render
def _fmt(v, sem=None):
    return Estimate(v, sem).format(3)


def render_markdown(cfg: CompareConfig, summary: dict) -> str:
    """``summary.md``: the comparison table, the LAMMPS checks, loops and notes."""
    from .response import PROFILE_METRICS
    tm = _table_metrics()
    rows = summary["packs"]
    head = ["mu", "Z", "excess/grain", "phi_bulk", "λ geometry"] + [PROFILE_METRICS[k].label for k in tm] + \
        ["Σ\\|p\\|/F", "isostatic reference Σ\\|p\\|/F", "verdict"]
    lines = ["# nullstress compare", "",
             f"{cfg.dim}D LAMMPS packs of {cfg.grains} grains (periodic width {cfg.width:g}, kappa = "
             f"{cfg.stiffness:g}), seeds {list(cfg.seeds)}; vertical pushes of {cfg.eps:g} m g on "
             f"{cfg.sources} sources at h = {cfg.height:g} per pack (stiffness-matrix linear response).", "",
             "Profile metrics are of the mean floor profile over every source of every seed (errors: bootstrap over "
             "sources); the other columns are means over seeds with standard errors.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for a in summary["table"]:
        cells = [f"{a['friction']:g}"] + [_fmt(a[k], a[k + "_sem"]) for k in
                                          ("Z", "excess_per_grain", "packing_fraction", "lambda_geometry")]
        cells += [_fmt(a[f"pooled_{k}"], a[f"pooled_{k}_sem"]) for k in tm + ["floor_abs_sum"]]
        cells += [_fmt(a["green_floor_abs_sum"], a["green_floor_abs_sum_sem"]), a["verdict"]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Flamant (elastic half-plane): FWHM/h = 1.287, two-peak index = 1, Σ|p| = F. The isostatic "
              "reference is the rigid-grain Green function of the same frictionless pack (rattlers dropped): "
              "top-down on an acyclic support graph where one exists, else the lowest isostatic basis "
              "(`isostatic.LowestBasis`).", ""]
    lines += ["Light-cone rules of `studies/light_cone` (R1: two peaks at ±√λ h with a central dip; R2: peak "
              "width / h falls with depth; R3: peak height decays as h^-1/2, not h^-1; errors by bootstrap over "
              "packs; a depth enters only where the mean profile over packs is resolved, relative standard error "
              "E < 0.25, and R2 and R3 need three such depths):", ""]
    for a in summary["table"]:
        lc = a.get("light_cone") or {}
        lines.append(f"- mu = {a['friction']:g}: {lc.get('summary', 'not computed')}")
    lines.append("")
    checks = summary["lammps_checks"]
    if checks:
        lines += ["LAMMPS `fix addforce` ground truth against the stiffness-matrix response (floor loads):", "",
                  "| mu | source | relative difference | LAMMPS linearity | contacts changed |", "|---|---|---|---|---|"]
        for c in checks:
            lines.append(f"| {c['friction']:g} | {c['source']} | {c['stiffness_vs_lammps_rel']:.3g} | "
                         f"{c['lammps_linearity']:.3g} | {c['contacts_changed']} |")
        lines.append("")
    notes = sorted({f"mu = {r['friction']:g}: {r['note']}" for r in rows if r.get("note")})
    loops = [f"mu = {r['friction']:g}, seed {r['seed']}: {r['loop_fraction']:.3f}" for r in rows]
    lines += ["Fraction of grains on closed loops of the §6.1 'lowest' support graph: " + "; ".join(loops) + ".", ""]
    if notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["Figures: `response_profiles.png`, "
              + ", ".join(f"`force_network_mu{mu:g}.png`" for mu in cfg.frictions) + ".", "",
              f"Wall time {summary['wall_time_s']:.0f} s."]
    return "\n".join(lines) + "\n"


def render_figures(out, cfg: CompareConfig, measurements) -> list:
    """``response_profiles.png`` (one panel per friction, :func:`nullstress.response.draw_floor_profiles`)
    and ``force_network_mu<mu>.png`` of the first seed's pack."""
    from .plots import figure, force_network, save
    from .response import draw_floor_profiles, pool
    out = Path(out)
    paths = []
    fig, axes = figure(1, len(cfg.frictions), figsize=(5 * len(cfg.frictions), 4), squeeze=False)
    for ax, mu in zip(axes[0], cfg.frictions):
        ms = [p for p in measurements if p.friction == mu]
        pooled = pool([p.ensemble for p in ms], n_boot=0)
        green, note = None, None
        greens = [p.green for p in ms if p.green is not None]
        if greens:
            gsum = np.nanmean([p.row["green_floor_abs_sum"] for p in ms])
            if gsum < 5:
                green = pool(greens, n_boot=0)
            else:  # the rigid-grain reference alternates in sign with loads of hundreds of F: off this scale
                note = f"isostatic reference: Σ|p| = {gsum:.3g} F (off scale)"
        lam = np.nanmean([p.row["lambda_geometry"] for p in ms])
        draw_floor_profiles(ax, {"LAMMPS pack, stiffness response": pooled}, green=green, green_note=note,
                            lam=lam, reference_label="Flamant (elastic)", cone_legend=True)
        ax.set_title(f"mu = {mu:g}: {len(pooled.floor)} sources, {len(ms)} packs", fontsize=9)
    fig.suptitle(f"{cfg.dim}D, {cfg.grains} grains, kappa = {cfg.stiffness:g}, h = {cfg.height:g}", fontsize=9)
    fig.tight_layout()
    paths.append(save(fig, out / "response_profiles.png"))
    for p in measurements:
        if p.seed != cfg.seeds[0]:
            continue
        fig, ax = figure(figsize=(8, 5))
        force_network(ax, p.network, title=f"force network, mu = {p.friction:g}, seed {p.seed}")
        paths.append(save(fig, out / f"force_network_mu{p.friction:g}.png"))
    return paths


# ---------------------------------------------------------------------------------------------- the job
def compare(out, config: CompareConfig | None = None, *, overwrite=False, progress=True) -> dict:
    """Run the comparison and write the report folder ``out``. Returns the summary dictionary.

    Every parameter and the folder are checked before any pack is poured (nothing is written on bad input).
    """
    from tqdm import tqdm

    from . import io

    cfg = (config or CompareConfig()).validated()
    out = check_output(out, overwrite)
    (out / "packs").mkdir(parents=True, exist_ok=True)
    (out / "responses").mkdir(exist_ok=True)
    t_start = time.perf_counter()

    jobs, pack_time = _pour_packs(out, cfg, overwrite, progress)
    measurements = []
    for mu, seed, path in tqdm(jobs, desc="responses", unit="pack", disable=not progress):
        p = measure_pack(io.read_network(path), cfg, mu, seed, lammps_check=(seed == cfg.seeds[0]),
                         log=str(path.with_suffix(".respond.log")))
        p.row["pack_seconds"] = pack_time.get(str(path), float("nan"))
        io.write_h5(out / "responses" / f"mu{mu:g}_seed{seed}.h5", p.tree, kind="response", overwrite=True)
        measurements.append(p)

    table = aggregate(cfg, measurements)
    for agg in table:
        agg["light_cone"] = light_cone_verdict(cfg, [p.network for p in measurements
                                                     if p.friction == agg["friction"]])
    render_figures(out, cfg, measurements)
    summary = {"config": asdict(cfg), "table": table, "packs": [p.row for p in measurements],
               "lammps_checks": [c for p in measurements for c in p.lammps_checks],
               "wall_time_s": time.perf_counter() - t_start}
    with io.atomic_output(out / "summary.json", overwrite=True) as tmp:
        tmp.write_text(json.dumps(summary, indent=1, default=float))
    with io.atomic_output(out / "summary.md", overwrite=True) as tmp:
        tmp.write_text(render_markdown(cfg, summary))
    return summary
