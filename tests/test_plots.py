"""Every figure function runs on small data without a display and draws what it says."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

from forcestate import plots
from forcestate.errors import InputError
from forcestate.excitation import modulated_sine
from forcestate.forcemap import force_state_map
from forcestate.pipeline import identify
from forcestate.plots._style import engineering_scale
from forcestate.simulate import measure, simulate
from forcestate.terms import Group

TRUTH = {"k1": 5.0e4, "k3": 5.0e10, "f_f": 8.0, "b1": 80.0}


def _truth_simulation():
    excitation = modulated_sine(10.0, 100.0, 12, 1000.0)
    return simulate(TRUTH, 0.9, excitation.force, excitation.sample_rate)


@pytest.fixture(scope="module")
def result():
    sim = _truth_simulation()
    recording = measure(sim, resolution=1.0 / 40000.0)
    return identify(recording, mass=0.9, terms=tuple(TRUTH), map_bins=(12, 12))


def _labels(fig):
    out = []
    for ax in fig.axes:
        out += [ax.get_xlabel(), ax.get_ylabel()]
        if hasattr(ax, "get_zlabel"):
            out.append(ax.get_zlabel())
    return [text for text in out if text]


def test_map_surface_keeps_holes_open(monkeypatch):
    from mpl_toolkits.mplot3d import Axes3D

    rng = np.random.default_rng(0)
    x = rng.uniform(-1e-3, 1e-3, 2000)
    v = rng.uniform(-0.1, 0.1, 2000)
    keep = (np.abs(x) > 3e-4) | (np.abs(v) > 0.03)  # a hole in the middle
    fmap = force_state_map(x[keep], v[keep], 1e5 * x[keep], bins=(10, 10))
    drawn = []
    original = Axes3D.plot_surface

    def spy(self, xs, ys, zs, *args, **kwargs):
        drawn.append((np.array(xs), np.array(ys), np.array(zs)))
        return original(self, xs, ys, zs, *args, **kwargs)

    monkeypatch.setattr(Axes3D, "plot_surface", spy)
    fig = plots.map_surface(fmap)
    assert isinstance(fig, Figure)
    ((xs, _, zs),) = drawn
    # the hole cells, counted from the samples themselves (fewer than min_count per cell)
    counts, _, _ = np.histogram2d(
        x[keep], v[keep], bins=(fmap.displacement_edges, fmap.velocity_edges)
    )
    holes = counts < fmap.min_count
    assert holes.sum() >= 4, holes.sum()
    # matplotlib gets NaN exactly at the holes (nothing interpolated into them) and every
    # other cell's mean 1e5 x [N] at its centre; cells are 2e-4 m wide, so the cell mean
    # of 1e5 x is within 1e5 * 1e-4 = 10 N of 1e5 times the centre
    np.testing.assert_array_equal(np.isnan(zs), holes, err_msg="holes left open")
    scale = xs[-1, 0] / fmap.displacement_centres[-1]  # the axis' display unit (mm)
    np.testing.assert_allclose(
        zs[~holes],
        1e5 * (xs / scale)[~holes],
        rtol=0,
        atol=10.0,
        err_msg="surface height = cell mean of F_T [N]",
    )
    labels = _labels(fig)
    assert any("[mm]" in t for t in labels) and any("[N]" in t for t in labels)


def test_map_image_and_counts(result):
    fmap = plots.display_map(result)
    fig = plots.map_image(fmap)
    assert len([ax for ax in fig.axes if ax.get_label() != "<colorbar>"]) == 2
    assert "samples per cell" in " ".join(_labels(fig))


def test_display_map_bins_every_settled_sample(result):
    shown = plots.display_map(result)
    # the fit map leaves out near-zero velocity for friction; the display map does not
    assert shown.count.sum() > result.force_map.count.sum()
    assert np.array_equal(shown.displacement_edges, result.force_map.displacement_edges)


def test_map_comparison_residual_small_away_from_zero_velocity(result):
    fig = plots.map_comparison(result)
    assert len(fig.axes) >= 3
    residual = plots.residual_map(result)
    vc = residual.velocity_centres
    away = np.abs(vc) > 0.3 * np.abs(vc).max()
    values = residual.mean[:, away]
    assert np.nanmax(np.abs(values)) < 2.0  # N, a good fit off the friction step


def test_time_histories_and_trajectory(result):
    fig = plots.time_histories(result)
    assert len(fig.axes) == 3
    labels = _labels(fig)
    assert "time t [s]" in labels
    assert any(t.startswith("applied force F [N]") for t in labels)
    fig = plots.state_trajectory(result)
    assert any("velocity x'" in t for t in _labels(fig))


def test_reconstruction_adds_families_in_paper_order(result):
    fig = plots.reconstruction(result)
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert titles[0] == "measured"
    assert titles[1].startswith("stiffness")
    assert titles[2].startswith("+ friction")
    assert titles[3].startswith("+ damping")
    # each panel's residual decreases as terms are added
    texts = [t.get_text() for ax in fig.axes for t in ax.texts if "RMS" in t.get_text()]
    rms = [float(t.split()[2]) for t in texts]
    assert rms == sorted(rms, reverse=True)
    # colours follow the term family
    colour = fig.axes[1].lines[1].get_color()
    assert colour.lower() == plots.GROUP_COLOURS[Group.STIFFNESS].lower()


def test_reconstruction_by_importance_and_bad_order(result):
    fig = plots.reconstruction(result, order="importance")
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    # the order expected from the true model on the simulator's own states: RMS of
    # k1 x 31 N, k3 x^3 22 N, f_f sign(x') 8 N, b1 x' 3.5 N (gaps far above the fit error)
    sim = _truth_simulation()
    x, v = sim.displacement, sim.velocity
    forces = {
        "k1": TRUTH["k1"] * x,
        "k3": TRUTH["k3"] * x**3,
        "f_f": TRUTH["f_f"] * np.sign(v),
        "b1": TRUTH["b1"] * v,
    }
    expected = sorted(forces, key=lambda n: -np.sqrt(np.mean(forces[n] ** 2)))
    assert [t.split(": ")[-1] for t in titles[1:]] == expected, titles
    with pytest.raises(InputError):
        plots.reconstruction(result, order="alphabetical")


def test_stiffness_damping_curves(result):
    fig = plots.stiffness_damping_curves(result)
    left, right = fig.axes[:2]
    assert "displacement" in left.get_xlabel() and "velocity" in right.get_xlabel()
    legend = [t.get_text() for t in right.get_legend().get_texts()]
    assert any("friction" in t for t in legend) and any("damping" in t for t in legend)


def test_effective_properties_with_errors_and_model():
    f = np.array([5.0, 10.0, 20.0, 5.0, 10.0, 20.0])
    a = np.array([1e-3] * 3 + [2e-3] * 3)
    k = 1e5 + 1e3 * f
    b = 30.0 - 0.5 * f
    curve = {"label": "memory model", "frequency": np.linspace(5, 20, 20)}
    curve.update(k_eff=1e5 + 1e3 * curve["frequency"], b_eff=30.0 - 0.5 * curve["frequency"])
    fig = plots.effective_properties(
        f,
        a,
        k,
        b,
        k_eff_stderr=np.full(6, 500.0),
        b_eff_stderr=np.full(6, 0.5),
        model_curves=[curve],
    )
    axes = fig.axes
    assert len(axes) == 4
    assert "frequency" in axes[0].get_xlabel() and "[mm]" in axes[1].get_xlabel()
    assert "[kN/m]" in axes[0].get_ylabel() and "b_eff" in axes[2].get_ylabel()
    assert any(line.get_label() == "memory model" for line in axes[0].lines)
    with pytest.raises(InputError):
        plots.effective_properties(f, a[:2], k, b)


def test_engineering_scale():
    assert engineering_scale([0.0008], "m") == (1e3, "mm")
    assert engineering_scale([0.05], "m/s") == (1e3, "mm/s")
    assert engineering_scale([120.0], "N") == (1.0, "N")
    assert engineering_scale([1.2e5], "N/m") == (1e-3, "kN/m")
    assert engineering_scale([3.0], "N/m^3") == (1.0, "N/m^3")


def test_save_figures_writes_each_format(result, tmp_path):
    figures = {"traj": plots.state_trajectory(result)}
    written = plots.save_figures(figures, tmp_path / "out", ("png", "svg"))
    assert sorted(p.name for p in written) == ["traj.png", "traj.svg"]
    assert (tmp_path / "out" / "traj.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in (tmp_path / "out" / "traj.svg").read_bytes()[:2000]
    with pytest.raises(InputError):
        plots.save_figures(figures, tmp_path, ("gif",))


def test_identification_figures_are_all_figures(result):
    figures = plots.identification_figures(result)
    assert len(figures) == 7
    for caption, fig in figures.values():
        assert caption and isinstance(fig, Figure)
