"""Precision-recall curves of a KITTI evaluation as pictures (``eval-kitti --plot`` and the
run report)."""

from __future__ import annotations

from pathlib import Path

from fit.evaluation.kitti_eval import DIFFICULTIES


def plot_curves(result, folder: Path) -> list[Path]:
    """One PNG of precision-recall curves per class and IoU (3D, BEV, 2D box, AOS) in ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    recall = np.linspace(0, 1, 41)
    for cls, metrics in result.curves.items():
        for iou in next(iter(metrics.values())):
            fig, axes = plt.subplots(1, 4, figsize=(16, 4), sharey=True)
            for ax, metric in zip(axes, ("bbox", "bev", "3d", "aos")):
                for level, name in enumerate(DIFFICULTIES):
                    ap = result.ap[cls][metric]["R40"][iou][level]
                    ax.plot(recall, metrics[metric][iou][level], label=f"{name} (AP|R40 {ap:.2f})")
                ax.set_title(f"{cls} {metric} @ {iou}")
                ax.set_xlabel("recall: share of the level's ground-truth cars found")
                ax.set_xlim(0, 1)
                ax.set_ylim(0, 1.02)
                ax.grid(alpha=0.3)
                ax.legend(loc="lower left", fontsize=8)
            axes[0].set_ylabel("precision (orientation similarity for aos)")
            fig.tight_layout()
            path = folder / f"pr_{cls.lower()}_{iou}.png"
            fig.savefig(path, dpi=80)
            plt.close(fig)
            written.append(path)
    return written
