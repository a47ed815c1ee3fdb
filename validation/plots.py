"""The studies' figures (matplotlib, Agg backend: no display)."""
from __future__ import annotations

import os


def subplots(ncols, width=5.0, height=4.0):
    """A matplotlib figure (Agg backend, no display) with ncols axes in one row."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, axes[0]


def finish_axes(ax, xlabel, ylabel, title=None):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)


def save_figure(fig, out_dir, name, suptitle=None):
    """Save a figure as out_dir/name (PNG) and close it; returns name."""
    import matplotlib.pyplot as plt
    if suptitle:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, name), dpi=110)
    plt.close(fig)
    return name
