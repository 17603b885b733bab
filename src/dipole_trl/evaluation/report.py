"""Result tables and plots of :func:`~dipole_trl.evaluation.evaluate` and the blind baseline."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["results_table", "plot_success"]


def _cell(result: Mapping[str, Any]) -> tuple:
    return (result["task"], result["level"], result.get("variant"), result["split"])


def _blind_of(results: Sequence[Mapping[str, Any]]) -> dict[tuple, Mapping[str, Any]]:
    return {_cell(r): r for r in results if r.get("policy") == "blind"}


def _rate(result: Mapping[str, Any] | None) -> str:
    if result is None:
        return "-"
    return f"{result['success_rate']:.2f} ({result['successes']}/{result['trials']})"


def _split_label(result: Mapping[str, Any]) -> str:
    variant = result.get("variant")
    return result["split"] if variant is None else f"{result['split']} ({variant})"


def _label(result: Mapping[str, Any]) -> str | None:
    """A trained row is named by its model; a baseline row by the baseline."""
    if result.get("policy") == "trained":
        return result.get("model") or "trained"
    return result.get("policy")


def _policy_names(results: Sequence[Mapping[str, Any]]) -> list:
    return list(dict.fromkeys(_label(r) for r in results if r.get("policy") != "blind"))


def results_table(results: Sequence[Mapping[str, Any]]) -> str:
    """A markdown table: one row per task, level, split and masking, the blind baseline beside.

    Args:
        results: dicts from :func:`evaluate` and :func:`blind_replay` (a blind result is
            shown beside every policy result of its task, level, variant and split). A
            ``"policy"`` column appears when the policy results carry a ``"policy"`` name.

    Returns:
        The table, rows in the order given (a blind result without a policy result of
        its cell gets a row of its own).

    Examples:
        >>> rows = [dict(task="close_box", level="L0", split="iid", masked=None,
        ...              trials=10, successes=9, success_rate=0.9),
        ...         dict(task="close_box", level="L0", split="iid", masked=None,
        ...              trials=10, successes=1, success_rate=0.1, policy="blind")]
        >>> print(results_table(rows))
        | task | level | split | masking | success | successes / trials | blind replay |
        |---|---|---|---|---|---|---|
        | close_box | L0 | iid | none | 0.90 | 9 / 10 | 0.10 (1/10) |
    """
    blind = _blind_of(results)
    named = any(name is not None for name in _policy_names(results))
    head = (
        ["task", "level", "split"]
        + (["policy"] if named else [])
        + ["masking", "success", "successes / trials", "blind replay"]
    )
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    shown = set()
    for r in results:
        if r.get("policy") == "blind":
            continue
        shown.add(_cell(r))
        cells = [r["task"], r["level"], _split_label(r)] + (
            [str(_label(r) or "-")] if named else []
        )
        cells += [
            r.get("masked") or "none",
            f"{r['success_rate']:.2f}",
            f"{r['successes']} / {r['trials']}"
            # failures on a non-finite action or unstable physics: shown, never hidden
            + (f" ({r['diverged']} diverged)" if r.get("diverged") else ""),
            _rate(blind.get(_cell(r))),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    for cell, b in blind.items():
        if cell not in shown:
            cells = (
                [b["task"], b["level"], _split_label(b)]
                + (["-"] if named else [])
                + ["-", "-", "-", _rate(b)]
            )
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_success(results: Sequence[Mapping[str, Any]], path: str | os.PathLike) -> str:
    """A PNG bar chart: success rate per split (groups) and masking (bars), blind replay marked.

    Each group is one task / level / split; its bars are the maskings (``policy
    masking`` when several policies are given) in the order they first appear, each labelled ``successes/trials``; a black dashed segment
    across the group marks the blind baseline of that cell. Uses matplotlib's Agg
    backend (no display).

    Args:
        results: dicts from :func:`evaluate` and :func:`blind_replay`.
        path: the PNG to write (parent folders are created).

    Returns:
        ``str(path)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    blind = _blind_of(results)
    policy_rows = [r for r in results if r.get("policy") != "blind"]
    cells = list(dict.fromkeys(_cell(r) for r in policy_rows)) or list(blind)
    several = len(_policy_names(results)) > 1

    def series(r):
        masked = r.get("masked") or "none"
        return f"{_label(r)} {masked}" if several else masked

    maskings = list(dict.fromkeys(series(r) for r in policy_rows))
    width = 0.8 / max(len(maskings), 1)
    fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(cells) + 1) + 1.4, 3.6), dpi=120)
    for j, masking in enumerate(maskings):
        for g, cell in enumerate(cells):
            match = [r for r in policy_rows if _cell(r) == cell and series(r) == masking]
            if not match:
                continue
            r = match[-1]
            x = g - 0.4 + width * (j + 0.5)
            ax.bar(x, r["success_rate"], width, color=f"C{j}", label=masking if g == 0 else None)
            ax.text(
                x,
                r["success_rate"] + 0.02,
                f"{r['successes']}/{r['trials']}",
                ha="center",
                fontsize=7,
            )
    for g, cell in enumerate(cells):
        if cell in blind:
            label = (
                "blind replay" if g == next(i for i, c in enumerate(cells) if c in blind) else None
            )
            ax.hlines(
                blind[cell]["success_rate"],
                g - 0.45,
                g + 0.45,
                colors="k",
                linestyles="--",
                label=label,
            )
    ax.set_xticks(range(len(cells)))
    ax.set_xticklabels(
        [f"{t} {lv}\n{s}" + (f" ({v})" if v else "") for t, lv, v, s in cells], fontsize=8
    )
    ax.set_ylim(0, 1.1)
    ax.set_ylabel("success rate")
    ax.legend(
        title="masked", fontsize=7, title_fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0)
    )
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)
