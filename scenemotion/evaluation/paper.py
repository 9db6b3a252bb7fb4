"""The paper's own numbers (Wang et al., CVPR 2022, Tables 1-3 and the supplement), printed beside ours.

They come from PROX (and Matterport3D in the supplement) with SMPL-X and VPoser: a different dataset, body
model and feature set, so orderings compare, values do not. Cells are (without, with) optimisation.
"""

from __future__ import annotations

#: Table 1 (PROX) and the supplement's anchor table (Matterport3D): method -> metric -> (w/o, w/)
TABLE1 = {
    "PROX": {
        "Baseline": {"anchor_entropy": (2.62, 2.60), "anchor_cluster": (2.44, 2.40),
                     "position_entropy": (2.63, 2.61), "position_cluster": (0.68, 0.67)},
        "Baseline + S": {"anchor_entropy": (2.74, 2.73), "anchor_cluster": (2.55, 2.53),
                         "position_entropy": (2.69, 2.68), "position_cluster": (0.79, 0.78)},
        "Baseline + S + R": {"anchor_entropy": (2.77, 2.73), "anchor_cluster": (2.57, 2.53),
                             "position_entropy": (2.72, 2.70), "position_cluster": (0.83, 0.80)},
    },
    "Matterport3D": {
        "Baseline": {"anchor_entropy": (2.54, 2.50), "anchor_cluster": (2.45, 2.44),
                     "position_entropy": (2.51, 2.50), "position_cluster": (0.58, 0.56)},
        "Baseline + S": {"anchor_entropy": (2.63, 2.61), "anchor_cluster": (2.53, 2.53),
                         "position_entropy": (2.54, 2.54), "position_cluster": (0.64, 0.65)},
        "Baseline + S + R": {"anchor_entropy": (2.70, 2.68), "anchor_cluster": (2.59, 2.58),
                             "position_entropy": (2.68, 2.66), "position_cluster": (0.72, 0.72)},
    },
}

#: Table 2 (PROX): planning method -> (STD at 1/6, 1/3, 1/2, 2/3, 5/6 in metres, user study mean (sd) of 5)
TABLE2 = {
    "standard": ((0.0, 0.0, 0.0, 0.0, 0.0), "4.31 (0.48)"),
    "random": ((0.346, 0.566, 0.628, 0.523, 0.324), "2.52 (0.53)"),
    "shared": ((0.297, 0.483, 0.603, 0.485, 0.281), "3.52 (0.45)"),
    "neural": ((0.286, 0.446, 0.508, 0.415, 0.233), "4.27 (0.52)"),
}

#: Table 3 (PROX): method -> FD (w/o, w/), APD (w/o, w/); "Ours" / "Ours*" are our rows "ours" / "ours_star"
TABLE3 = {
    "SA-CSGN": {"fd": (176.20, 175.28), "apd": (2.13, 2.15)},
    "Wang et al.": {"fd": (121.22, 120.01), "apd": (0.00, 0.00)},
    "SAMP": {"fd": (115.34, 114.22), "apd": (2.56, 2.57)},
    "Ours*": {"fd": (126.46, 124.52), "apd": (2.46, 2.46)},
    "Ours": {"fd": (112.74, 111.65), "apd": (2.77, 2.78)},
}

#: supplement: physical plausibility in % (w/o, w/) and the user study; PROX and Matterport3D (with its APD)
PHYSICAL = {
    "PROX": {
        "SA-CSGN": {"non_collision": (92.37, 98.21), "contact": (97.16, 98.72), "user_study": "2.74 (0.97)"},
        "Wang et al.": {"non_collision": (93.88, 98.72), "contact": (98.31, 99.35), "user_study": "3.42 (1.06)"},
        "SAMP": {"non_collision": (94.92, 99.31), "contact": (98.18, 99.32), "user_study": "3.46 (0.96)"},
        "Ours*": {"non_collision": (94.52, 99.28), "contact": (98.22, 99.27), "user_study": "3.28 (0.94)"},
        "Ours": {"non_collision": (95.93, 99.61), "contact": (98.33, 99.35), "user_study": "3.68 (0.84)"},
    },
    "Matterport3D": {
        "SA-CSGN": {"apd": (2.24, 2.26), "non_collision": (91.51, 99.08), "contact": (99.11, 99.33)},
        "Wang et al.": {"apd": (0.00, 0.00), "non_collision": (93.78, 99.42), "contact": (99.32, 99.35)},
        "SAMP": {"apd": (2.46, 2.48), "non_collision": (94.35, 99.32), "contact": (99.28, 99.35)},
        "Ours*": {"apd": (2.34, 2.38), "non_collision": (94.12, 99.08), "contact": (99.18, 99.32)},
        "Ours": {"apd": (2.57, 2.60), "non_collision": (95.72, 99.42), "contact": (99.32, 99.36)},
    },
}

#: our completion methods under the paper's names
METHOD_NAMES = {"ours": "Ours", "ours_star": "Ours*", "linear": "Linear interpolation"}


def paper_numbers() -> dict:
    """All of the above as one JSON-able dict (results.json's `paper`)."""
    return {"source": "Wang et al., CVPR 2022, Tables 1-3 and supplement", "table1": TABLE1,
            "table2": {k: {"std": v[0], "user_study": v[1]} for k, v in TABLE2.items()}, "table3": TABLE3,
            "physical": PHYSICAL}
