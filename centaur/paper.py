"""The seed paper's numbers (Centaur, ICCV 2025: real navtest / navsafe, Hydra-MDP V2-99 +
ResNet-34 on 8 A100s), the row names and column order of its tables, as ``reproduce`` prints them
beside ours. Numbers only: nothing here is computed."""

from __future__ import annotations

from navsafe.categories import navsafe_categories

COLS = ("NC", "DAC", "EP", "C", "TTC", "PDMS")  # the paper's column order
RESULT_COL = {"NC": "no_at_fault_collisions", "DAC": "drivable_area_compliance", "EP": "ego_progress",
              "C": "comfort", "TTC": "time_to_collision_within_bound", "PDMS": "pdms"}
#: category name -> code, in the paper's Table 4 column order (navsafe.categories)
CATEGORY_CODES = {c.name: c.code for c in navsafe_categories()}

#: the paper's numbers (real navtest / navsafe, Hydra-MDP V2-99 + ResNet-34 on 8 A100s)
PAPER_T1 = {
    "Hydra (base)": (98.4, 97.8, 86.5, 100.0, 93.9, 90.3),
    "Fallback, KL Divergence": (99.1, 99.2, 9.6, 100.0, 96.7, 63.1),
    "Fallback, Full Entropy": (99.6, 99.4, 13.2, 100.0, 99.1, 65.9),
    "Fallback, Semantic Entropy": (99.7, 99.5, 10.4, 100.0, 98.9, 65.3),
    "Fallback, Cluster Entropy": (99.7, 99.5, 8.2, 100.0, 99.3, 64.2),
    "TTT, KL Divergence": (98.9, 98.1, 86.0, 100.0, 94.4, 91.5),
    "TTT, Full Entropy": (99.3, 98.5, 85.7, 100.0, 97.1, 91.8),
    "Hydra-SE (TTT, Semantic Entropy)": (99.2, 98.5, 85.7, 100.0, 97.1, 91.8),
    "Centaur (TTT, Cluster Entropy)": (99.5, 98.9, 85.9, 100.0, 98.0, 92.6),
    "Human": (100.0, 100.0, 87.5, 99.9, 100.0, 94.8),
}
PAPER_T2 = {"Centaur (TTT, Cluster Entropy)": "92.10 +- 0.33", "Hydra-SE (TTT, Semantic Entropy)": "91.87 +- 0.19",
            "Hydra (base)": "91.26 (ensemble, one run)", "Ego Status MLP": "66.40 +- 0.94"}
PAPER_T3 = {"KL Divergence": (1500, 41.3, 68.3), "Full Entropy": (0.8, 61.7, 70.4),
            "Semantic Entropy": (0.8, 62.5, 72.2), "Cluster Entropy": (0.8, 62.8, 73.6),
            "Select All": (None, 100.0, 15.6), "Select None": (None, 0.0, 84.4)}
PAPER_T4_COUNTS = (7, 23, 45, 28, 51, 12, 8, 5, 39, 11, 229)
PAPER_T4 = {  # RDBT YLLT EXR UNPL ENR UNTS OTLC NLA BWTH YLD Overall
    "Constant velocity": (0.0, 3.8, 3.6, 0.0, 2.9, 7.4, 0.0, 6.4, 6.3, 3.8, 3.41),
    "Ego Status MLP": (28.9, 22.7, 26.0, 8.9, 37.7, 28.0, 35.0, 8.8, 33.4, 22.1, 24.10),
    "Hydra (base)": (32.6, 34.3, 37.7, 64.9, 65.5, 59.6, 43.3, 38.1, 35.7, 71.6, 56.47),
    "Hydra-SE (TTT, Semantic Entropy)": (62.2, 53.9, 50.5, 57.8, 72.0, 65.6, 74.0, 57.6, 64.4, 84.6, 62.84),
    "Centaur (TTT, Cluster Entropy)": (76.5, 65.0, 61.4, 73.6, 75.0, 85.2, 83.6, 79.8, 60.2, 59.3, 74.14),
    "Human": (96.4, 97.6, 95.2, 94.3, 97.2, 95.8, 94.1, 93.7, 90.7, 91.5, 94.65),
}
PAPER_T6 = {  # PDMS, amortised latency ms (A100); Hydra-SE^f = semantic entropy with f frames
    "Hydra (base)": (90.3, 243.9), "Fallback, KL Divergence": (63.1, 263.2), "TTT, KL Divergence": (91.5, 357.1),
    "Hydra-SE (TTT, Semantic Entropy)": (91.8, 312.5), "Fallback, Semantic Entropy": (65.3, 256.4),
}
#: the paper's supp. Table 7 varies Hydra-SE; we vary Centaur (PDMS of Hydra-SE^f and its selective row)
PAPER_T6_VARIANTS = {"Centaur, F=3": "Hydra-SE^3: 91.5", "Centaur, F=2": "Hydra-SE^2: 91.3",
                     "Centaur, F=1": "Hydra-SE^1: 91.4", "Centaur, selective": "Hydra-SE^4 selective: 91.3, 279.6 ms"}
#: the regression rows (seed paper Tables 2, 4; supp. Tables 5, 6, 8)
TF, LTF, TF_SE = "TransFuser", "LTF", "TransFuser-SE (TTT, Semantic Entropy)"
PAPER_T2_REGRESSION = {TF: "83.88 +- 0.45", LTF: "83.52 +- 0.55"}
PAPER_T4_REGRESSION = {
    LTF: (42.8, 70.2, 43.8, 59.4, 70.6, 55.3, 55.8, 31.5, 62.8, 47.5, 53.74),
    TF: (47.3, 55.1, 35.6, 55.7, 66.3, 51.7, 56.2, 42.7, 55.2, 61.6, 51.87),
}
#: supp. Table 6 (NAVSIM v1.0, one seed): NC, DAC, EP, C, TTC, PDMS
PAPER_T5 = {TF: (97.1, 91.9, 79.3, 100.0, 91.9, 83.4), TF_SE: (97.9, 92.9, 80.1, 100.0, 94.1, 85.7)}
PAPER_T6_REGRESSION = {  # PDMS, latency ms (A100)
    TF: (83.4, 103.1), "TransFuser, Fallback, Evidential": (60.6, 108.7),
    "TransFuser, Fallback, Semantic Entropy": (59.9, 109.9), "TransFuser, TTT, Evidential": (84.2, 149.3),
    TF_SE: (85.7, 153.8), "TransFuser-SE, TTT* (SVD)": (83.8, 157.6),
}
#: supp. Table 8, TransFuser: (measure, threshold) -> (TPR, accuracy)
PAPER_T8_REGRESSION = {("Evidential", 0.1): (47.2, 34.9), ("Evidential", 0.3): (32.6, 48.2),
                       ("Evidential", 0.5): (26.9, 59.5), ("Evidential", 0.7): (23.5, 62.8),
                       ("Evidential", 0.9): (7.4, 71.2), ("Semantic Entropy", 0.8): (35.3, 63.1),
                       ("Select All", None): (100.0, 24.1), ("Select None", None): (0.0, 75.9)}
MEASURE_ROWS = (("kl", "KL Divergence", "hydra_ttt_kl"), ("full", "Full Entropy", "hydra_ttt_full"),
                ("semantic", "Semantic Entropy", "hydra_se"), ("cluster", "Cluster Entropy", "centaur"))
