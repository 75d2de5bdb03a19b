"""Contact sheet of simulated captures (``docs/img/simulator.png``).

``python -m phenofuse.simulate.contact_sheet docs/img/simulator.png`` renders one capture
per stage and shows the RGB image, the 800-nm image, the thermal image and the organ
labels side by side.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from phenofuse.simulate.api import simulate_capture

STAGES = (
    (31.0, "BBCH 31 (stem elongation)"),
    (65.0, "BBCH 65 (flowering)"),
    (87.0, "BBCH 87 (maturity)"),
)
LABEL_COLOURS = np.array(
    [
        [0.45, 0.33, 0.22],
        [0.6, 0.8, 0.3],
        [0.15, 0.55, 0.15],
        [0.95, 0.8, 0.3],
        [0.6, 0.25, 0.1],
        [0.8, 0.8, 0.8],
    ]
)


def contact_sheet(path: str | Path, resolution_scale: float = 0.25, seed: int = 0) -> Path:
    """Render the three stages and save the figure (PNG) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(STAGES), 4, figsize=(16, 3.3 * len(STAGES)))
    for row, (bbch, title) in enumerate(STAGES):
        cap = simulate_capture(
            stage_bbch=bbch, resolution_scale=resolution_scale, seed=seed, correspondence=False
        )
        rgb = cap.images["rgb_left"].astype(float)
        rgb = np.clip(rgb / np.percentile(rgb, 99.5), 0, 1) ** (1 / 2.2)
        nir = cap.images["ms800"]
        th = cap.images["thermal"]
        lab = LABEL_COLOURS[cap.renders["ms800"].labels]
        panels = [
            (rgb, None, "RGB (left)"),
            (nir, "gray", "800 nm (DN)"),
            (th, "inferno", "thermal (°C)"),
            (lab, None, "labels (ms800)"),
        ]
        for col, (img, cmap, name) in enumerate(panels):
            ax = axes[row, col]
            im = ax.imshow(img, cmap=cmap)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{title} - {name}" if col == 0 else name, fontsize=9)
            if cmap == "inferno":
                fig.colorbar(im, ax=ax, fraction=0.035)
    fig.text(
        0.5,
        0.005,
        "labels: soil brown, stem light green, leaf green, ear gold, damaged leaf red-brown",
        ha="center",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0.015, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)
    return path


if __name__ == "__main__":
    contact_sheet(sys.argv[1] if len(sys.argv) > 1 else "docs/img/simulator.png")
