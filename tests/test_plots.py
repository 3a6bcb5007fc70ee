"""Figure details a reader relies on."""

import numpy as np

from benchmarks.plots import heatmaps


def entry(n_seeds: int) -> dict:
    grid = np.linspace(0.5, 1.5, 3)
    mass, length = np.meshgrid(grid, grid, indexing="ij")
    return {
        "shape": [3, 3],
        "strict_mean": np.full(9, 0.5).tolist(),
        "mass_multipliers": mass.ravel().tolist(),
        "length_multipliers": length.ravel().tolist(),
        "n_seeds": n_seeds,
    }


def test_heatmap_titles_count_seeds_in_words():
    agg = {
        ("pendulum", "pilco", "natural"): {"mass_length": entry(1)},
        ("pendulum", "pilco", "pi"): {"mass_length": entry(3)},
    }
    fig = heatmaps(agg, "pendulum")
    titles = sorted(ax.get_title() for ax in fig.axes if ax.get_title())
    assert titles == ["PILCO (natural) (1 seed)", "Π-PILCO (3 seeds)"]
