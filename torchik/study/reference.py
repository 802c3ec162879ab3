"""The reference study's published figures (Fontinele 2015, Tables 3–12), as data.

These are the study's numbers, transcribed so that the report can print them beside torchik's own measured
figures with a ratio; they are never used as results. Units are the study's: joint errors in rad², planar
trajectory distances in centimetres (``TRAJ_UNIT_M``), the 6R arms in metres. See study.md §7 and its
known-issue notes: several of these figures look implausible (the HP6 test MS column repeats the planar one;
PUMA joint MSE of 3e-2 rad² cannot give 1e-5 m trajectory errors).
"""

from __future__ import annotations

__all__ = [
    "MODELS",
    "SELECTED",
    "SELECTION_XI",
    "TEST_MS",
    "TRAJECTORY",
    "TRAJ_UNIT_M",
    "KNOWN_ISSUES",
    "KS",
]

#: The six models the study compares, in its order (the order of :data:`torchik.study.registry.REGISTRY`; a test
#: checks that they agree). ``torchik study --help`` lists them from here, without importing the models.
MODELS: tuple[str, ...] = ("RBFN", "LMN", "LWR", "LLM", "CP", "KSOM")

#: Selected hyper-parameters (Tables 3–5). KSOM: (units, K); LWR: the cutoff w_cut; others: units Q.
SELECTED: dict[str, dict[str, object]] = {
    "planar2r": {"RBFN": {"Q": 25, "width": 18.8363}, "LMN": {"Q": 23, "width": 16.9372}, "LWR": {"w_cut": 8.928e-02},
                 "LLM": {"units": 121}, "CP": {"units": 121}, "KSOM": {"units": 529, "K": 100}},
    "puma560": {"RBFN": {"Q": 88, "width": 0.67941}, "LMN": {"Q": 100, "width": 0.68932}, "LWR": {"w_cut": 0.4333e-02},
                "LLM": {"units": 64}, "CP": {"units": 256}, "KSOM": {"units": 121, "K": 4}},
    "hp6": {"RBFN": {"Q": 97, "width": 0.68034}, "LMN": {"Q": 91, "width": 0.67622}, "LWR": {"w_cut": 0.4333e-02},
            "LLM": {"units": 64}, "KSOM": {"units": 36, "K": 16}, "CP": {"units": 169}},
}

#: Validation ξ of the selected cell, ξ_{i*j*} (Tables 3–5), rad².
SELECTION_XI: dict[str, dict[str, float]] = {
    "planar2r": {"RBFN": 9.5120e-07, "LMN": 1.1106e-06, "LWR": 2.2465e-05, "LLM": 8.5333e-04, "CP": 6.9802e-03,
                 "KSOM": 2.2204e-02},
    "puma560": {"RBFN": 1.7666e-01, "LMN": 1.9884e-01, "LWR": 2.2207e-01, "LLM": 2.6783e-01, "CP": 2.9048e-01,
                "KSOM": 3.2598e-01},
    "hp6": {"RBFN": 8.3337e-08, "LMN": 1.6837e-07, "LWR": 4.7437e-05, "LLM": 1.8570e-04, "KSOM": 2.1869e-04,
            "CP": 5.0027e-03},
}

#: Test selection metric MS (Tables 6, 8, 10), rad², best first.
TEST_MS: dict[str, dict[str, float]] = {
    "planar2r": {"LMN": 1.1851e-07, "RBFN": 1.5853e-07, "LWR": 3.7442e-06, "LLM": 1.4222e-04, "CP": 1.1633e-03,
                 "KSOM": 3.7007e-03},
    "puma560": {"RBFN": 2.9443e-02, "LMN": 3.3140e-02, "LWR": 3.7012e-02, "LLM": 4.4638e-02, "CP": 4.8413e-02,
                "KSOM": 5.4330e-02},
    "hp6": {"RBFN": 1.3890e-08, "LMN": 1.1851e-07, "LWR": 3.7442e-06, "LLM": 1.4748e-04, "CP": 6.9652e-04,
            "KSOM": 3.7007e-03},
}

#: Length unit of the study's trajectory distances, in metres (the planar arm is reported in cm).
TRAJ_UNIT_M: dict[str, float] = {"planar2r": 0.01, "puma560": 1.0, "hp6": 1.0}

#: Mean trajectory distances d per kind (Tables 7, 9, 11), in TRAJ_UNIT_M units. The 6R tables call the helix
#: "círculo".
TRAJECTORY: dict[str, dict[str, dict[str, float]]] = {
    "planar2r": {
        "RBFN": {"circle": 1.11886e-03, "spiral": 8.5567e-04},
        "LMN": {"circle": 2.71742e-03, "spiral": 2.5439e-03},
        "LLM": {"circle": 1.9109e-03, "spiral": 2.9804e-03},
        "LWR": {"circle": 6.1579e-03, "spiral": 6.0411e-03},
        "CP": {"circle": 9.2302e-02, "spiral": 1.0441e-01},
        "KSOM": {"circle": 7.6006e-01, "spiral": 6.0525e-01},
    },
    "puma560": {
        "LWR": {"helix": 1.1434e-05, "sine": 8.1371e-06},
        "RBFN": {"helix": 3.3048e-05, "sine": 7.8976e-07},
        "LMN": {"helix": 3.3145e-05, "sine": 8.7097e-07},
        "LLM": {"helix": 5.1688e-04, "sine": 8.9477e-04},
        "CP": {"helix": 1.9933e-03, "sine": 1.9274e-03},
        "KSOM": {"helix": 2.2198e-03, "sine": 3.7109e-03},
    },
    "hp6": {
        "RBFN": {"helix": 6.1744e-09, "sine": 2.2324e-09},
        "LMN": {"helix": 1.0912e-08, "sine": 1.0797e-08},
        "LWR": {"helix": 2.2574e-06, "sine": 2.0256e-06},
        "KSOM": {"helix": 4.8067e-04, "sine": 2.6448e-04},
        "CP": {"helix": 1.6633e-03, "sine": 1.9049e-03},
        "LLM": {"helix": 3.3865e-03, "sine": 5.1008e-04},
    },
}

#: Two-sample KS tests of the residuals of the two best models (Table 12), RBF × LMN, at 5 %.
KS: dict[str, dict[str, object]] = {
    "planar2r": {"models": ("RBFN", "LMN"), "pvalue": 4.7644e-179, "rejected": True},
    "puma560": {"models": ("RBFN", "LMN"), "pvalue": 4.1942e-01, "rejected": False},
    "hp6": {"models": ("RBFN", "LMN"), "pvalue": 2.4994e-09, "rejected": True},
}

#: Known issues of the study's published figures per robot (study.md §7), quoted where the report compares with
#: them.
KNOWN_ISSUES: dict[str, str] = {
    "hp6": "the study's HP6 test MS column repeats its planar values (LMN 1.1851e-07, LWR 3.7442e-06 and KSOM "
           "3.7007e-03 appear in both; study.md §7 known issue), so those three ratios compare against numbers that "
           "are most likely not HP6 measurements",
    "puma560": "the study's PUMA test MS (~3e-2 rad², about 0.17 rad per joint) cannot give its 1e-5 m "
               "trajectory errors (study.md §7 known issue); one of the two is wrong, so the PUMA ratios say "
               "little. torchik's data set uses one IK branch with unwrapped angles (study.md §3)",
}
