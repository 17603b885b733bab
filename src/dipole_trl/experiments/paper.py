"""The paper's own success rates, transcribed from its LaTeX tables, for orientation only.

Tang et al., *DIPOLE* (source ``/work/shared/paper``): Table 1 "Cross-task performance
comparison" (``tab:cross_task``), Table 2 "Ablation study on CloseBox"
(``tab:ablation``), Table S3 "Cross-randomization-level performance"
(``tab:cross_randomization``), Table S4 "stability" (``tab:stability``), Table S5
"Emergent capability" (``tab:emergence``). The paper runs RoboVerse tasks in another
simulator: its numbers sit in separate, labelled columns of the tables and are never
compared cell by cell with this library's. Values are copied as printed (Table 1 prints
``0.1`` and ``0`` for some cells).

Keys use this library's names: models as ``make_policy`` names, tasks as ``make_env``
names (``AlphabetSoup`` -> ``pick_soup``, ``Butter`` -> ``pick_butter``,
``OrangeJuice`` -> ``pick_juice``, ``Tomato`` -> ``pick_tomato``).
"""

from __future__ import annotations

from dipole_trl.configs.encoders import MODEL_NAMES, model_class

__all__ = [
    "PAPER_MODEL_NAMES",
    "PAPER_TASK_NAMES",
    "PAPER_CROSS_TASK",
    "PAPER_CROSS_LEVEL",
    "PAPER_DISPERSION",
    "PAPER_EMERGENCE",
    "PAPER_ABLATION",
    "DP3_METAWORLD",
    "PAPER_ROW_OF",
    "paper_row",
]

#: the paper's column names (each model's ``display_name`` in :mod:`dipole_trl.configs.encoders`)
PAPER_MODEL_NAMES = {name: model_class(name).display_name for name in MODEL_NAMES}

#: the paper's task names
PAPER_TASK_NAMES = {
    "close_box": "CloseBox",
    "stack_cube": "StackCube",
    "pick_soup": "AlphabetSoup",
    "pick_butter": "Butter",
    "pick_juice": "OrangeJuice",
    "pick_tomato": "Tomato",
}

#: The paper's four pick tasks are LIBERO-Object's (run there through RoboVerse): a row of
#: the LIBERO suite reads the paper's row of its task, as the tabletop's pick tasks do.
PAPER_ROW_OF = {
    "libero/alphabet_soup": "pick_soup",
    "libero/butter": "pick_butter",
    "libero/orange_juice": "pick_juice",
    "libero/tomato_sauce": "pick_tomato",
}


def paper_row(name: str) -> str:
    """The key of the paper's tables for one of our task (or level) names.

    Examples:
        >>> paper_row("libero/tomato_sauce"), paper_row("pick_tomato"), paper_row("L1")
        ('pick_tomato', 'pick_tomato', 'L1')
    """
    return PAPER_ROW_OF.get(name, name)


_MODELS_T1 = (
    "dipole",
    "rgb_resnet18",
    "rgbd_resnet18",
    "rgbd_vit",
    "rgbd_multimae",
    "pc_dp3",
    "pc_ponderv2",
)


def _rows(table: dict[str, tuple[float, ...]]) -> dict[str, dict[str, float]]:
    return {row: dict(zip(_MODELS_T1, values, strict=True)) for row, values in table.items()}


#: Table 1: ``{task: {model: rate}}`` (each task averaged over levels and splits), and "average"
PAPER_CROSS_TASK: dict[str, dict[str, float]] = _rows(
    {
        "close_box": (0.96, 0.35, 0.53, 0.48, 0.49, 0.58, 0.75),
        "stack_cube": (0.03, 0.1, 0.06, 0, 0.01, 0, 0),
        "pick_soup": (0.79, 0.22, 0.24, 0.61, 0.48, 0, 0),
        "pick_butter": (0.88, 0.72, 0.62, 0.68, 0.69, 0, 0),
        "pick_juice": (0.53, 0.17, 0.18, 0.31, 0.33, 0.07, 0.08),
        "pick_tomato": (0.72, 0.08, 0.11, 0.13, 0.14, 0, 0),
        "average": (0.65, 0.27, 0.29, 0.32, 0.33, 0.11, 0.14),
    }
)

#: Table S3: ``{level: {model: rate}}``, averaged over all tasks
PAPER_CROSS_LEVEL: dict[str, dict[str, float]] = _rows(
    {
        "L0": (0.68, 0.46, 0.43, 0.44, 0.48, 0.12, 0.19),
        "L1": (0.64, 0.17, 0.23, 0.36, 0.32, 0.13, 0.15),
        "L2": (0.64, 0.19, 0.21, 0.20, 0.20, 0.08, 0.08),
    }
)

#: Table S4: relative dispersion in percent (the paper does not define it)
PAPER_DISPERSION: dict[str, dict[str, float]] = _rows(
    {
        "cross_task": (30.0, 52.80, 48.48, 45.49, 43.86, 126.19, 133.33),
        "cross_level": (2.53, 32.72, 35.01, 45.28, 37.23, 5.06, 15.43),
    }
)

#: Table S5: ``{(task, level): {model: rate}}`` where both unimodal baselines fail (<= 1 %)
PAPER_EMERGENCE: dict[tuple[str, str], dict[str, float]] = {
    ("pick_soup", "L1"): {"rgb_resnet18": 0.00, "pc_dp3": 0.00, "dipole": 0.67},
    ("pick_soup", "L2"): {"rgb_resnet18": 0.00, "pc_dp3": 0.00, "dipole": 0.73},
    ("pick_tomato", "L1"): {"rgb_resnet18": 0.01, "pc_dp3": 0.00, "dipole": 0.68},
    ("pick_tomato", "L2"): {"rgb_resnet18": 0.01, "pc_dp3": 0.00, "dipole": 0.81},
}

#: Table 2 (CloseBox only): ``{model: {(level, split): rate}}``
PAPER_ABLATION: dict[str, dict[tuple[str, str], float]] = {
    model: dict(
        zip([(lv, sp) for lv in ("L0", "L1", "L2") for sp in ("iid", "ood")], values, strict=True)
    )
    for model, values in {
        "dipole": (1.00, 0.97, 0.94, 0.95, 0.95, 0.95),
        "dipole_no_residual": (0.76, 0.82, 0.52, 0.52, 0.94, 0.86),
        "dipole_no_dropout": (0.86, 0.80, 0.70, 0.67, 0.95, 0.93),
        "dipole_concat": (0.80, 0.76, 0.87, 0.86, 0.69, 0.66),
        "dipole_early_fusion": (0.00, 0.00, 0.00, 0.00, 0.46, 0.40),
        "rgb_resnet18": (0.81, 0.52, 0.40, 0.20, 0.42, 0.32),
        "pc_dp3": (0.82, 0.60, 0.73, 0.77, 0.82, 0.38),
    }.items()
}


#: DP3's published MetaWorld success (%), 10 demonstrations: Ze et al., "3D Diffusion
#: Policy", RSS 2024 (arXiv 2403.03954), Appendix C, Table XVIII, as printed (mean +- std
#: over seeds 0-2, each seed the mean of its 5 best evaluations of 20 episodes, one every
#: 200 of 1,000 epochs), with the paper's difficulty group. Task -> (group, DP3 mean, DP3
#: std, Diffusion Policy mean, Diffusion Policy std). Group means of that table: DP3 90.9
#: easy, 61.6 medium, 31.7 hard, 49.0 very hard.
DP3_METAWORLD: dict[str, tuple[str, float, float, float, float]] = {
    "metaworld/assembly": ("hard", 99, 1, 15, 1),
    "metaworld/basketball": ("medium", 98, 2, 85, 6),
    "metaworld/bin-picking": ("medium", 34, 30, 15, 4),
    "metaworld/box-close": ("medium", 42, 3, 30, 5),
    "metaworld/button-press-topdown": ("easy", 100, 0, 98, 1),
    "metaworld/coffee-push": ("medium", 94, 3, 67, 4),
    "metaworld/door-open": ("easy", 99, 1, 98, 3),
    "metaworld/drawer-open": ("easy", 100, 0, 93, 3),
    "metaworld/hammer": ("medium", 76, 4, 15, 6),
    "metaworld/handle-pull": ("easy", 53, 11, 27, 22),
    "metaworld/pick-place": ("hard", 12, 4, 0, 0),
    "metaworld/push-wall": ("medium", 49, 8, 20, 3),
    "metaworld/reach": ("easy", 24, 1, 18, 2),
    "metaworld/soccer": ("medium", 18, 3, 14, 4),
    "metaworld/sweep": ("medium", 96, 3, 18, 8),
    "metaworld/sweep-into": ("medium", 15, 5, 10, 4),
}
