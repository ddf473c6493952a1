"""Isotropic-compression control (issue 6, campaign-ready sweep): does the cone need the deposition history?

    python studies/response_friction/isotropic_control.py [--grains 800] [--seeds 1 2] [--sources 32]

Builds, for each seed, a frictionless pack compressed isotropically in a periodic box and then given a
floor and loaded by gravity (``nullstress.packing.isotropic``), and beside it a frictionless gravity pour of
the same size, width and kappa (``nullstress.packing.pour``, as run.py's quick size). Measures the
prestressed stiffness-matrix linear response (LAMMPS-validated, tests/test_response.py) of sources at two
heights, and writes results/isotropic_control.json, results/isotropic_control.md and
results/figures/isotropic_control_h*.png. Paper §6.4 (Fig. 1), §6.2.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from nullstress import response as rs
from nullstress.packing.isotropic import IsotropicParams, isotropic
from nullstress.packing.pour import PourParams, pour

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run import fmt  # noqa: E402  (the study's one table formatter)

HERE = Path(__file__).resolve().parent
# area per disk of diameters uniform in [0.8, 1.2]: pi/4 <d^2> = pi/4 (1 + 0.2^2/3)
AREA = math.pi / 4 * (1 + 0.2**2 / 3)
PHI_J = 0.842  # packing fraction the isotropic compression jams at (2D, uniform:0.2; measured, see .md)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def structure(net):
    """Counts and fabric: excess (N_c+N_w-dM)/M, Z, mean overlap/d, fabric and stress anisotropy.

    The stress ratio ``K = Σ f R n_x² / Σ f R n_y²`` is σ^xx/σ^yy of the grain-grain contacts (§4
    stress ``Σ f n^i n^j R``); the fabric ``<n_y²> - <n_x²>`` is > 0 for vertically aligned contacts.
    """
    c = net.counts()
    v = net.vertical
    n, f = net.normals, net.normal_forces
    R = np.linalg.norm(net.branch_vectors, axis=1)
    K = float(np.sum(f * R * n[:, 0] ** 2) / np.sum(f * R * n[:, v] ** 2))
    fab = float(np.mean(n[:, v] ** 2) - np.mean(n[:, 0] ** 2))
    z = net.coordination()
    ok = (~net.fixed) & (z >= net.dim + 1)
    dZ = float(z[ok].mean() - 2 * net.dim)
    return {"excess_per_grain": c["excess_per_grain"], "Z": c["Z"], "dZ_nonrattler": dZ,
            "one_over_dZ": 1 / dZ if dZ > 0 else float("nan"),
            "mean_overlap_d": float(np.mean(net.overlaps) / net.mean_diameter),
            "stress_ratio_K": K, "fabric_anisotropy": fab, "residual_mg": net.max_residual(),
            "max_tangential": float(np.abs(net.tangential_forces).max()) if net.n_contacts else 0.0,
            "height_d": float((net.positions[:, v].max() - net.positions[:, v].min()) / net.mean_diameter)}


def responses(net, heights, k):
    out = {}
    for h in heights:
        src = rs.choose_sources(net, k, height=h, seed=0)
        out[h] = rs.stiffness_responses(net, src)
    return out


def row(label, R, nets, cfg):
    ens = rs.ensemble(R, bin_width=cfg["bin"], x_max=cfg["x_max"])
    m = ens.metrics
    st = [structure(n) for n in nets]
    r = {"pack": label, "n_sources": len(R), "h": m["h"]["value"]}
    for key in ("fwhm_over_h", "two_peak_index", "floor_abs_sum", "peaks_over_h", "above_fraction", "floor_sum"):
        r[key], r[key + "_sem"] = m[key]["value"], m[key]["sem"]
    for key in st[0]:
        r[key] = float(np.mean([s[key] for s in st]))
    return r, ens



def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grains", type=int, default=800)
    ap.add_argument("--width", type=float, default=40.0, help="periodic width of both packs (mean diameters)")
    ap.add_argument("--kappa", type=float, default=1e4)
    ap.add_argument("--pressure", type=float, default=10.0,
                    help="isotropic pressure P d/(m g); 10 ≈ the mean pressure of a 20 d gravity pack")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--heights", type=float, nargs="+", default=[4.0, 8.0])
    ap.add_argument("--sources", type=int, default=32)
    ap.add_argument("--out", default=str(HERE / "results"))
    a = ap.parse_args(argv)
    outdir = Path(a.out)
    (outdir / "figures").mkdir(parents=True, exist_ok=True)
    cfg = {"grains": a.grains, "width": a.width, "kappa": a.kappa, "pressure": a.pressure, "seeds": a.seeds,
           "heights": a.heights, "sources": a.sources, "bin": 0.1, "x_max": 2.0, "radii": "uniform:0.2"}
    # a box of the pour's width at jamming: height / width = N a / (phi_J W^2)
    aspect = a.grains * AREA / (PHI_J * a.width**2)
    t0 = time.perf_counter()
    packs = {"isotropic": [], "gravity pour": []}
    for s in a.seeds:
        t = time.perf_counter()
        packs["isotropic"].append(isotropic(params=IsotropicParams(
            grains=a.grains, seed=s, stiffness=a.kappa, pressure=a.pressure, aspect=aspect)))
        log(f"isotropic seed {s}: {time.perf_counter() - t:.0f} s")
        t = time.perf_counter()
        packs["gravity pour"].append(pour(PourParams(grains=a.grains, seed=s, stiffness=a.kappa, width=a.width,
                                                     sides="periodic", friction=0.0)))
        log(f"pour seed {s}: {time.perf_counter() - t:.0f} s")
    rows, ens = [], {}
    for label, nets in packs.items():
        per_h = {h: [] for h in a.heights}
        for net in nets:
            for h, R in responses(net, a.heights, a.sources).items():
                per_h[h] += R
        for h in a.heights:
            r, e = row(label, per_h[h], nets, cfg)
            r["set_h"] = h
            rows.append(r)
            ens[(label, h)] = e
    iso_md = [{k: n.metadata[k] for k in ("iso_phi", "iso_pressure", "iso_steps", "settle_steps", "width",
                                          "iso_relaxes", "wall_time_s")} for n in packs["isotropic"]]
    for h in a.heights:
        rs.plot_profiles(outdir / "figures" / f"isotropic_control_h{h:g}.png",
                         {f"{lab}, h≈{h:g} d": ens[(lab, h)] for lab in packs},
                         title=f"frictionless, kappa={a.kappa:g}, {a.grains} disks, width {a.width:g}, "
                               f"{len(a.seeds)} seed(s) x {a.sources} sources: isotropic history vs gravity pour")
    wall = time.perf_counter() - t0
    res = {"study": "response_friction/isotropic_control", "config": {**cfg, "aspect": aspect},
           "wall_time_s": wall, "isotropic_packs": iso_md,
           "structure": {lab: [structure(n) for n in nets] for lab, nets in packs.items()}, "table": rows}
    (outdir / "isotropic_control.json").write_text(json.dumps(res, indent=1, default=float))
    head = ("| pack | h (d) | n | FWHM/h | two-peak index | Σ\\|p\\| | peak/h | above frac. | excess/M | δZ | "
            "mean overlap/d | K=σxx/σyy | fabric <ny²-nx²> |\n|" + "---|" * 13)
    lines = [f"Isotropic-compression control ({wall:.0f} s here): {a.grains} frictionless disks "
             f"(uniform:0.2), kappa = {a.kappa:g}, periodic width {a.width:g} d, seeds {a.seeds}, "
             f"{a.sources} sources per height and pack, stiffness-matrix linear response. Isotropic packs: "
             f"compressed in a fully periodic box (fix deform, no gravity) to P = {a.pressure:g} m g/d "
             f"(relaxed P = " + ", ".join(f"{m['iso_pressure']:.3g}" for m in iso_md) + ", phi = " +
             ", ".join(f"{m['iso_phi']:.4f}" for m in iso_md) + "), then floor + gravity, settled to the pour "
             "criterion. Errors: bootstrap over sources (metrics), mean over packs (structure).", "", head]
    for r in rows:
        lines.append(f"| {r['pack']} | {r['h']:.2f} | {r['n_sources']} | {fmt(r['fwhm_over_h'], r['fwhm_over_h_sem'])} | "
                     f"{fmt(r['two_peak_index'], r['two_peak_index_sem'])} | {fmt(r['floor_abs_sum'], r['floor_abs_sum_sem'])} | "
                     f"{fmt(r['peaks_over_h'], r['peaks_over_h_sem'])} | {fmt(r['above_fraction'], r['above_fraction_sem'])} | "
                     f"{fmt(r['excess_per_grain'])} | {fmt(r['dZ_nonrattler'])} | {fmt(r['mean_overlap_d'])} | "
                     f"{fmt(r['stress_ratio_K'])} | {fmt(r['fabric_anisotropy'])} |")
    lines += ["", "Figures: " + ", ".join(f"`figures/isotropic_control_h{h:g}.png`" for h in a.heights)]
    text = "\n".join(lines) + "\n"
    (outdir / "isotropic_control.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
