"""Report plot helpers: the numbers they draw and the files they write."""

from __future__ import annotations

import numpy as np
import pytest

from testbed.experiments.plots import draw_error_against, plot_error_against, plot_icl_gain, plot_navigation_metrics


def _rows():
    rows = []
    for layout, scale in (("a", 1.0), ("b", 2.0)):
        for f in (0.1, 0.5, 1.0):
            rows.append({"layout": layout, "fraction": f, "min_ade": scale * (1 - f / 2), "min_fde": scale * (2 - f)})
    return rows


def test_error_curve_draws_the_mean_over_layouts():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    draw_error_against(ax, _rows(), "fraction", log_x=True)
    ade, fde = ax.get_lines()
    assert list(ade.get_xdata()) == [0.1, 0.5, 1.0]
    np.testing.assert_allclose(fde.get_ydata(), [1.5 * (2 - f) for f in (0.1, 0.5, 1.0)])
    assert ax.get_xscale() == "log"
    plt.close(fig)


def test_plot_files(tmp_path):
    assert plot_error_against(_rows(), "fraction", tmp_path / "e.png", group="layout").stat().st_size > 1000
    rows = [{"layout": lay, "method": m, "min_fde": v} for lay in ("x", "y")
            for m, v in (("zero_shot", 2.0), ("pg_es", 1.5), ("random", 2.2))]
    assert plot_icl_gain(rows, tmp_path / "g.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="no 'zero_shot' rows for layouts"):
        plot_icl_gain([r for r in rows if not (r["layout"] == "y" and r["method"] == "zero_shot")], tmp_path / "h.png")
    nav = [{"agent": a, "density": d, "collision_rate": c, "collision_rate_lo": c / 2, "collision_rate_hi": c * 1.5,
            "success_rate": 1 - c, "time_to_goal_s": 10 + d} for a, k in (("cv", 0.1), ("trajicl", 0.05))
           for d, c in ((0.1, k), (0.3, 2 * k), (0.5, 3 * k))]
    assert plot_navigation_metrics(nav, tmp_path / "n.png").stat().st_size > 1000
    named = [{**r, "density": {0.1: "low", 0.3: "medium", 0.5: "high"}[r["density"]]} for r in nav]
    assert plot_navigation_metrics(named, tmp_path / "m.png").stat().st_size > 1000


def test_adaptation_plot_uses_the_helpers(tmp_path):
    from testbed.experiments.adaptation import plot_adaptation

    per_layout = [{"layout": lay, "method": m, "min_fde": v, "min_ade": v / 2} for lay in ("x", "y")
                  for m, v in (("zero_shot", 2.0), ("pg_es_min", 1.5))]
    payload = {"summary": {"zero_shot": {"min_fde": 2.0}, "pg_es_min": {"min_fde": 1.5}}, "layouts": [["x", 0], ["y", 1]],
               "per_layout": per_layout, "pool_curve": [{**r, "fraction": f} for r in _rows()[:1] for f in (0.1, 1.0)],
               "examples_curve": [{"num_examples": m, "min_ade": 1.0, "min_fde": 2.0 - m / 10} for m in (0, 4, 8)]}
    plot_adaptation(payload, tmp_path)
    assert (tmp_path / "adaptation.png").exists() and (tmp_path / "icl_gain.png").exists()
