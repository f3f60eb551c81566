"""The PNG of a sweep's aggregate (`tvflow sweep --png`); matplotlib is imported lazily."""

from __future__ import annotations

from pathlib import Path

from ._plots import _pyplot


def png_sweep(file: Path, aggregate: list[dict], *, title: str) -> Path | None:
    """A sweep's aggregate: one panel per column, one bar per override combination.

    Returns the file, or None without matplotlib.
    """
    plt = _pyplot()
    if plt is None:
        return None

    stats = [k for k in aggregate[0] if k not in ("overrides", "runs", "errors")]
    labels = [
        "\n".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in e["overrides"].items()) or "base"
        for e in aggregate
    ]
    fig, axes = plt.subplots(
        len(stats), 1, figsize=(max(4.0, 1.2 * len(aggregate) + 2), 2.2 * len(stats)), squeeze=False
    )
    for ax, stat in zip(axes[:, 0], stats, strict=True):
        values = [e[stat] if e[stat] is not None else float("nan") for e in aggregate]
        ax.bar(range(len(values)), values, color="tab:blue")
        ax.set_ylabel(stat, fontsize=8)
        ax.set_xticks(range(len(values)), labels if ax is axes[-1, 0] else [""] * len(values))
        ax.tick_params(labelsize=7)
    axes[0, 0].set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(file, dpi=120)
    plt.close(fig)
    return file
