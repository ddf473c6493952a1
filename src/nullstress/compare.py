"""The main job: frictionless against frictional packs, side by side with every prediction (paper §6.4).

``nullstress compare`` with no arguments runs the built-in default:

* 2D LAMMPS packs of 1000 polydisperse disks, periodic width 40, kappa = 1e4, mu = 0 and mu = 0.5, 2 seeds;
* on each pack, a perturbation ensemble: vertical pushes on sources at height h = 10 above the floor, the
  response from the prestressed stiffness matrix (one factorisation per pack), checked against LAMMPS's own
  ``fix addforce`` re-settle on one source per friction;
* the isostatic solver (counting, the §4 Green function on the §6.1 "lowest" support graph) and the mean-field
  prediction (``λ`` from the geometric tensor, cone at ``±√λ h``) on the same packs;
* a report folder: ``summary.md``, ``summary.json``, the pack files, response files, response profiles beside
  the references, and a force-network picture of each pack.

Packs run in parallel worker processes (one LAMMPS instance each); everything else is numpy/scipy.
"""
from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["CompareConfig", "compare"]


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
        if self.dim not in (2, 3):
            raise InputError(f"--dim {self.dim}: expected 2 or 3")
        if not self.frictions or any(m < 0 for m in self.frictions):
            raise InputError(f"--frictions {self.frictions}: expected one or more mu >= 0")
        if not self.seeds:
            raise InputError("--seeds: expected at least one seed")
        if self.sources < 1:
            raise InputError(f"--sources {self.sources}: expected >= 1")
        if self.height <= 0:
            raise InputError(f"--height {self.height}: expected a source height > 0 (mean diameters)")
        if self.width < 3 * self.height:
            raise InputError(f"--width {self.width} is under 3 x --height {self.height}: the response would "
                             f"wrap around the periodic box; use a width of at least 4-5 h")
        return self


def _pack_job(args):
    """Worker: pour one pack and write it (runs in its own process, with its own LAMMPS)."""
    params, path, log = args
    from . import io
    from .packing.pour import PourParams, pour
    t0 = time.perf_counter()
    net = pour(PourParams(**params), log=log)
    io.write_network(path, net, overwrite=True)
    return str(path), time.perf_counter() - t0


def _verdict(m):
    """Null-stress (two peaks on a cone), elastic (one broad peak), or neither, from the floor profile.

    A response whose floor loads mostly cancel (``Σ|p| > 2 |Σp|``: strong mixed signs, the near-isostatic
    frictionless case of the response issue) has no well-defined peak shape and is called so.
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


def _fmt(v, sem=None, nd=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    if sem is None or not math.isfinite(sem):
        return f"{v:.{nd}g}"
    return f"{v:.{nd}g} ± {sem:.2g}"


def _mean_sem(vals):
    a = np.asarray([v for v in vals if v is not None and np.isfinite(v)], float)
    if len(a) == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else float("nan")


def compare(out, config: CompareConfig | None = None, *, overwrite=False, progress=True) -> dict:
    """Run the comparison and write the report folder ``out``. Returns the summary dictionary."""
    from tqdm import tqdm

    from . import io, isostatic, response
    from .plots import figure, force_network, save

    cfg = (config or CompareConfig()).validated()
    out = Path(out)
    if not out.parent.exists():
        raise InputError(f"folder {out.parent} does not exist: create it or choose another --out")
    if (out / "summary.md").exists() and not overwrite:
        raise InputError(f"{out} already holds a report: pass --overwrite to replace it, or choose another --out")
    (out / "packs").mkdir(parents=True, exist_ok=True)
    (out / "responses").mkdir(exist_ok=True)
    t_start = time.perf_counter()

    # 1. packs, in parallel LAMMPS processes ------------------------------------------------------------
    jobs = []
    for mu in cfg.frictions:
        for seed in cfg.seeds:
            params = {"dim": cfg.dim, "grains": cfg.grains, "friction": float(mu), "seed": int(seed),
                      "width": cfg.width, "stiffness": cfg.stiffness, "sides": "periodic"}
            path = out / "packs" / f"mu{mu:g}_seed{seed}.h5"
            jobs.append((mu, seed, path, params))
    todo = [(p, path, str(path.with_suffix(".log"))) for mu, seed, path, p in jobs
            if overwrite or not path.exists()]
    pack_time = {}
    if todo:
        ctx = mp.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=max(1, min(cfg.parallel, len(todo))), mp_context=ctx) as pool:
            futs = [pool.submit(_pack_job, t) for t in todo]
            for fut in tqdm(cf.as_completed(futs), total=len(futs), desc="LAMMPS packs", unit="pack",
                            disable=not progress):
                path, secs = fut.result()
                pack_time[path] = secs

    # 2. per pack: counting, solver, mean field, response ------------------------------------------------
    rows = []
    ensembles = {}
    greens = {}
    lammps_checks = []
    nets = {}
    for mu, seed, path, _ in tqdm(jobs, desc="responses", unit="pack", disable=not progress):
        net = io.read_network(path)
        nets[(mu, seed)] = net
        cnt = net.counts()
        bulk = net.bulk_stats()
        sup = isostatic.support_graph(net, rule="lowest")
        try:
            lam_geom = response.meanfield_lambda(net, sup)
        except Exception:  # noqa: BLE001 - reported as n/a
            lam_geom = float("nan")
        loops = isostatic.loop_statistics(net, sup)
        summ, tree, ens, gens = response.respond(net, n_sources=cfg.sources, eps=cfg.eps, height=cfg.height,
                                                  method="stiffness", seed=int(seed), green=(mu == 0),
                                                  bin_width=max(0.1, 2.0 / cfg.height))
        io.write_h5(out / "responses" / f"mu{mu:g}_seed{seed}.h5", tree, kind="response", overwrite=True)
        ensembles.setdefault(mu, []).append(ens)
        if gens is not None:
            greens.setdefault(mu, []).append(gens)
        m = ens.metrics
        rows.append({"friction": mu, "seed": seed, "grains": net.n_free, "Z": cnt["Z_with_walls"],
                     "Z_bulk": bulk["Z_bulk"], "excess_per_grain": cnt["excess_per_grain"],
                     "packing_fraction": bulk["packing_fraction"], "max_residual_mg": net.max_residual(),
                     "lambda_geometry": lam_geom,
                     "loop_fraction": loops.get("fraction_on_loops", float("nan")),
                     "lambda_from_peaks": m["lambda_from_peaks"]["value"],
                     "fwhm_over_h": m["fwhm_over_h"]["value"], "two_peak_index": m["two_peak_index"]["value"],
                     "floor_abs_sum": m["floor_abs_sum"]["value"], "floor_sum": m["floor_sum"]["value"],
                     "green_two_peak_index": (gens.metrics["two_peak_index"]["value"] if gens else float("nan")),
                     "green_fwhm_over_h": (gens.metrics["fwhm_over_h"]["value"] if gens else float("nan")),
                     "green_floor_abs_sum": (gens.metrics["floor_abs_sum"]["value"] if gens else float("nan")),
                     "verdict": _verdict(m), "note": summ.get("note", ""), "pack_seconds": pack_time.get(str(path), float("nan"))})
        # ground truth: LAMMPS fix addforce on a few sources of the first seed
        if cfg.lammps_check and seed == cfg.seeds[0]:
            src = response.choose_sources(net, cfg.lammps_check, height=cfg.height, seed=int(seed))
            # A pack loaded from its file has lost LAMMPS's tangential-spring history, so LAMMPS re-settles
            # it into a slightly different static state (``base``); the stiffness response is taken about that
            # same state, so that the check compares the two methods and not two states.
            sim, base = response.lammps_session(net, log=str(path.with_suffix(".respond.log")))
            with sim:
                lam_resp = response.lammps_responses(sim, base, src, cfg.eps)
            stiff = response.stiffness_responses(base, src, cfg.eps)
            for a, b in zip(stiff, lam_resp):
                da, db = np.asarray(a.floor_loads), np.asarray(b.floor_loads)
                rel = float(np.abs(da - db).sum() / max(np.abs(db).sum(), 1e-300))
                lammps_checks.append({"friction": mu, "seed": seed, "source": int(a.source),
                                      "stiffness_vs_lammps_rel": rel, "lammps_linearity": float(b.linearity),
                                      "contacts_changed": int(b.contacts_changed)})

    # 3. aggregate over seeds ---------------------------------------------------------------------------
    keys = ["Z", "Z_bulk", "excess_per_grain", "packing_fraction", "lambda_geometry", "lambda_from_peaks",
            "fwhm_over_h", "two_peak_index", "floor_abs_sum", "green_two_peak_index", "green_fwhm_over_h",
            "green_floor_abs_sum",
            "max_residual_mg"]
    table = []
    for mu in cfg.frictions:
        rs = [r for r in rows if r["friction"] == mu]
        agg = {"friction": mu, "packs": len(rs)}
        for k in keys:
            agg[k], agg[k + "_sem"] = _mean_sem([r[k] for r in rs])
        # the verdict of the pooled ensemble (every source of every seed), with bootstrap errors over sources
        floors = np.concatenate([e.floor for e in ensembles[mu]])
        centres = ensembles[mu][0].centres
        pooled = response.profile_metrics(centres, floors.mean(axis=0))
        rng = np.random.default_rng(0)
        boot = [response.profile_metrics(centres, floors[rng.integers(0, len(floors), len(floors))].mean(axis=0))
                for _ in range(200)] if len(floors) > 1 else []
        pm = {k: {"value": v, "sem": float(np.nanstd([b[k] for b in boot], ddof=1)) if boot else float("nan")}
              for k, v in pooled.items()}
        abs_sums = np.concatenate([e.per_source["floor_abs_sum"] for e in ensembles[mu]])
        sums = np.concatenate([e.per_source["floor_sum"] for e in ensembles[mu]])
        pm["floor_abs_sum"] = {"value": float(abs_sums.mean()), "sem": float(abs_sums.std(ddof=1) / np.sqrt(len(abs_sums)))
                               if len(abs_sums) > 1 else float("nan")}
        pm["floor_sum"] = {"value": float(sums.mean()), "sem": float("nan")}
        for k in ("fwhm_over_h", "two_peak_index", "lambda_from_peaks", "peaks_over_h"):
            agg[f"pooled_{k}"], agg[f"pooled_{k}_sem"] = pm[k]["value"], pm[k]["sem"]
        agg["pooled_floor_abs_sum"], agg["pooled_floor_abs_sum_sem"] = pm["floor_abs_sum"]["value"], pm["floor_abs_sum"]["sem"]
        agg["sources"] = int(len(floors))
        agg["verdict"] = _verdict(pm)
        table.append(agg)

    # 4. figures ---------------------------------------------------------------------------------------
    fig, axes = figure(1, len(cfg.frictions), figsize=(5 * len(cfg.frictions), 4), squeeze=False)
    Xf = np.linspace(-3, 3, 400)
    for ax, mu in zip(axes[0], cfg.frictions):
        ens_list = ensembles[mu]
        floor = np.concatenate([e.floor for e in ens_list])
        X = ens_list[0].centres
        mean = floor.mean(axis=0)
        sem = floor.std(axis=0, ddof=1) / np.sqrt(len(floor)) if len(floor) > 1 else None
        ax.errorbar(X, mean, yerr=sem, fmt="o-", ms=2, lw=1, capsize=1, label="LAMMPS pack, stiffness response")
        if mu in greens:
            g = np.concatenate([e.floor for e in greens[mu]]).mean(axis=0)
            gsum = np.nanmean([r["green_floor_abs_sum"] for r in rows if r["friction"] == mu])
            if gsum < 5:
                ax.plot(greens[mu][0].centres, g, "k:", lw=1, label="isostatic Green function")
            else:  # the rigid-grain reference alternates in sign with loads of hundreds of F: off this scale
                ax.plot([], [], "k:", lw=1, label=f"isostatic reference: Σ|p| = {gsum:.3g} F (off scale)")
        ax.plot(Xf, response.flamant(Xf), "k--", lw=1, label="Flamant (elastic)")
        lam = np.nanmean([r["lambda_geometry"] for r in rows if r["friction"] == mu])
        if np.isfinite(lam) and lam > 0:  # a negative λ (non-hyperbolic τ) has no real cone to draw
            for s in (-1, 1):
                ax.axvline(s * math.sqrt(lam), color="tab:gray", lw=0.8, ls="-.")
            ax.plot([], [], color="tab:gray", lw=0.8, ls="-.", label=f"mean-field cone ±√λ, λ={lam:.2f}")
        ax.axhline(0, color="0.7", lw=0.5)
        ax.set_xlabel("x / h")
        ax.set_ylabel("floor load  p h / F")
        ax.set_title(f"mu = {mu:g}: {len(floor)} sources, {len(ens_list)} packs", fontsize=9)
        ax.legend(fontsize=7)
    fig.suptitle(f"{cfg.dim}D, {cfg.grains} grains, kappa = {cfg.stiffness:g}, h = {cfg.height:g}", fontsize=9)
    fig.tight_layout()
    save(fig, out / "response_profiles.png")
    for (mu, seed), net in nets.items():
        if seed != cfg.seeds[0]:
            continue
        fig, ax = figure(figsize=(8, 5))
        force_network(ax, net, title=f"force network, mu = {mu:g}, seed {seed}")
        save(fig, out / f"force_network_mu{mu:g}.png")

    # 5. summary ---------------------------------------------------------------------------------------
    summary = {"config": asdict(cfg), "table": table, "packs": rows, "lammps_checks": lammps_checks,
               "wall_time_s": time.perf_counter() - t_start}
    with io.atomic_output(out / "summary.json", overwrite=True) as tmp:
        tmp.write_text(json.dumps(summary, indent=1, default=float))
    lines = ["# nullstress compare", "",
             f"{cfg.dim}D LAMMPS packs of {cfg.grains} grains (periodic width {cfg.width:g}, kappa = "
             f"{cfg.stiffness:g}), seeds {list(cfg.seeds)}; vertical pushes of {cfg.eps:g} m g on "
             f"{cfg.sources} sources at h = {cfg.height:g} per pack (stiffness-matrix linear response).", "",
             "Profile metrics are of the mean floor profile over every source of every seed (errors: bootstrap over "
             "sources); the other columns are means over seeds with standard errors.", "",
             "| mu | Z | excess/grain | phi_bulk | λ geometry | λ from peaks | FWHM/h | two-peak index | "
             "Σ\\|p\\|/F | isostatic reference Σ\\|p\\|/F | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for a in table:
        lines.append(f"| {a['friction']:g} | {_fmt(a['Z'], a['Z_sem'])} | "
                     f"{_fmt(a['excess_per_grain'], a['excess_per_grain_sem'])} | "
                     f"{_fmt(a['packing_fraction'], a['packing_fraction_sem'])} | "
                     f"{_fmt(a['lambda_geometry'], a['lambda_geometry_sem'])} | "
                     f"{_fmt(a['pooled_lambda_from_peaks'], a['pooled_lambda_from_peaks_sem'])} | "
                     f"{_fmt(a['pooled_fwhm_over_h'], a['pooled_fwhm_over_h_sem'])} | "
                     f"{_fmt(a['pooled_two_peak_index'], a['pooled_two_peak_index_sem'])} | "
                     f"{_fmt(a['pooled_floor_abs_sum'], a['pooled_floor_abs_sum_sem'])} | "
                     f"{_fmt(a['green_floor_abs_sum'], a['green_floor_abs_sum_sem'])} | {a['verdict']} |")
    lines += ["", "Flamant (elastic half-plane): FWHM/h = 1.287, two-peak index = 1, Σ|p| = F. The isostatic "
              "reference is the rigid-grain Green function of the same frictionless pack (rattlers dropped): "
              "top-down on an acyclic support graph where one exists, else the lowest isostatic basis "
              "(`isostatic.LowestBasis`).", ""]
    if lammps_checks:
        lines += ["LAMMPS `fix addforce` ground truth against the stiffness-matrix response (floor loads):", "",
                  "| mu | source | relative difference | LAMMPS linearity | contacts changed |", "|---|---|---|---|---|"]
        for c in lammps_checks:
            lines.append(f"| {c['friction']:g} | {c['source']} | {c['stiffness_vs_lammps_rel']:.3g} | "
                         f"{c['lammps_linearity']:.3g} | {c['contacts_changed']} |")
        lines.append("")
    notes = sorted({f"mu = {r['friction']:g}: {r['note']}" for r in rows if r.get("note")})
    loops = [f"mu = {r['friction']:g}, seed {r['seed']}: {r['loop_fraction']:.3f}" for r in rows]
    lines += ["Fraction of grains on closed loops of the §6.1 'lowest' support graph: " + "; ".join(loops) + ".", ""]
    if notes:
        lines += ["Notes:", ""] + [f"- {n}" for n in notes] + [""]
    lines += ["Figures: `response_profiles.png`, " + ", ".join(f"`force_network_mu{mu:g}.png`" for mu in cfg.frictions)
              + ".", "", f"Wall time {summary['wall_time_s']:.0f} s."]
    with io.atomic_output(out / "summary.md", overwrite=True) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    return summary
