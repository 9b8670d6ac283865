"""Directional against literal clusters on a vocabulary (issue 26, section 1).

Usage::

    .venv/bin/python benchmarks/cluster_purity.py --vocab ../shared/vocab/hydra_mdp_8192.npy \
        --average TARGETS/vocab_average.npy [--draws 50] [--candidates 100]

For each of ``--draws`` candidate sets (``sample_candidates`` with seeds 0..draws-1, weighted by
the targets' average train PDMS, as the planner draws them) and each rule: whether the "forward"
anchor is a standstill (under 1 m of progress), that anchor's progress, the cluster purity (the
share of candidates whose cluster is the one their lateral end point implies) and the mean size
of each of the five clusters. Prints a Markdown table.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from centaur.uncertainty import (
    CLUSTERINGS,
    cluster_purity,
    nearest_anchor,
    progress_m,
    sample_candidates,
    select_anchors,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vocab", required=True, help="(K, T, 3) .npy vocabulary (ego frame)")
    ap.add_argument("--average", required=True, help="the targets' vocab_average.npy (K, 7): last column the PDMS")
    ap.add_argument("--draws", type=int, default=50)
    ap.add_argument("--candidates", type=int, default=100)
    args = ap.parse_args()
    vocab = torch.from_numpy(np.load(args.vocab)).to(torch.float64)
    average = np.load(args.average)
    if average.shape[0] != len(vocab):
        raise SystemExit(f"{args.average}: {average.shape[0]} rows for a vocabulary of {len(vocab)}")
    rows = {c: {"still": 0, "progress": [], "purity": [], "sizes": []} for c in CLUSTERINGS}
    for seed in range(args.draws):
        cand = vocab[sample_candidates(average[:, -1], args.candidates, seed)]
        prog = progress_m(cand)
        for clusters, r in rows.items():
            anchors = select_anchors(cand, clusters)
            forward = float(prog[anchors[2]])
            r["still"] += forward < 1.0
            r["progress"].append(forward)
            r["purity"].append(cluster_purity(cand, anchors, clusters))
            r["sizes"].append(np.bincount(nearest_anchor(cand, anchors, clusters).numpy(), minlength=5))
    print(f"{args.draws} draws of M = {args.candidates} candidates from {args.vocab}, weighted by {args.average}\n")
    print('| clusters | "forward" anchor a standstill (< 1 m) | median progress of the forward anchor '
          "| purity (mean, min-max) | mean cluster sizes (sharp L .. sharp R) |")
    print("|---|---|---|---|---|")
    for clusters, r in rows.items():
        purity = np.array(r["purity"])
        sizes = ", ".join(f"{v:.1f}" for v in np.mean(r["sizes"], axis=0))
        print(f"| {clusters} | {r['still']} of {args.draws} draws | {np.median(r['progress']):.1f} m | "
              f"{purity.mean():.3f} ({purity.min():.2f}-{purity.max():.2f}) | {sizes} |")


if __name__ == "__main__":
    main()
