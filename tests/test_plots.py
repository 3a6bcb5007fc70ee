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


def test_learning_curve_orders_parallel_envs_on_one_clock(tmp_path):
    """Two Monitor files started 100 s apart: episodes are ordered by when they ended."""
    from benchmarks.plots import _monitor_curve

    for name, t_start, rows in (
        ("0", 1000.0, [(1.0, 10, 5.0), (2.0, 20, 150.0)]),
        ("1", 1100.0, [(3.0, 30, 1.0)]),
    ):
        lines = [f'#{{"t_start": {t_start}, "env_id": "x"}}', "r,l,t"]
        lines += [f"{r},{n},{t}" for r, n, t in rows]
        (tmp_path / f"{name}.monitor.csv").write_text("\n".join(lines) + "\n")
    seconds, returns = _monitor_curve(tmp_path, dt=0.5)
    # ended at 1005 s (r=1, 10 steps), 1101 s (r=3, 30 steps), 1150 s (r=2, 20 steps)
    assert returns == [1.0, 3.0, 2.0]
    assert seconds == [5.0, 20.0, 30.0]
    assert _monitor_curve(tmp_path / "none", dt=0.5) == ([], [])


def test_the_sweeps_panel_shows_each_sweeps_scale_error_on_a_log_axis():
    """On a system with 1-D sweeps only (the cart-pole), the third panel of the estimation
    figure draws each algorithm's median Φ_Π scale error along each sweep, floored at 1e-4
    for the log axis, beside the 5 % line."""
    from benchmarks.estimation_report import estimation_figure

    x = np.linspace(0.5, 1.5, 5)

    def sweep(name: str, error: list[float]) -> dict:
        group = {
            "seeds": [0, 1],
            "strict_measured": [0.5] * 5,
            "strict_estimated": [0.4] * 5,
            "median_scale_error": error,
        }
        return {
            f"{name}_multipliers": x.tolist(),
            "n_episodes": 100,
            "groups": {"pilco": group},
        }

    data = {
        "system": "cartpole",
        "error_step": 20,
        "grids": {
            "length": sweep("length", [0.2, 0.04, 0.0, 0.01, 0.3]),
            "mass": sweep("mass", [0.5, 0.2, 0.0, 0.1, 0.3]),
        },
    }
    fig = estimation_figure(data)
    panel = fig.axes[2]
    assert panel.get_yscale() == "log"
    lines = {line.get_label(): line.get_ydata() for line in panel.get_lines()}
    np.testing.assert_allclose(lines["Π-PILCO, length sweep"], [0.2, 0.04, 1e-4, 0.01, 0.3])
    np.testing.assert_allclose(lines["Π-PILCO, mass sweep"], [0.5, 0.2, 1e-4, 0.1, 0.3])
    assert any(np.all(np.asarray(line.get_ydata()) == 0.05) for line in panel.get_lines())
