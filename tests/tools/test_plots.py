"""pprobot_tools.plots: the figures carry the data they were given (Fig. 12 step references and
measured positions, Fig. 13 errors, torques) and are PNGs of the documented size."""
import numpy as np
import pytest
from matplotlib import image as mpimg

from pprobot_tools import figures as figures_module
from pprobot_tools import plots

C0, C3 = (0x1f / 255, 0x77 / 255, 0xb4 / 255), (0xd6 / 255, 0x27 / 255, 0x28 / 255)


@pytest.fixture
def figures(monkeypatch):
    """The figures each plot function makes, kept for inspection."""
    kept = []

    def subplots(*args, **kwargs):
        fig, axes = figures_module.subplots(*args, **kwargs)
        kept.append(fig)
        return fig, axes
    monkeypatch.setattr(plots, 'subplots', subplots)
    return kept


def colour_fraction(png, rgb, tol=0.02):
    img = mpimg.imread(png)[..., :3]
    return float(np.mean(np.all(np.abs(img - np.array(rgb)) < tol, axis=-1)))


def test_given_references_and_measurements_then_fig_12_has_both_per_axis(tmp_path, figures):
    t_ref, ref = [0.0, 1.25, 2.5], np.array([[48.0, 48.0], [80.0, 48.0], [80.0, 80.0]])
    t = np.linspace(0.0, 3.0, 301)
    meas = np.stack([64 + 10 * np.sin(t), 64 - 5 * np.cos(t)], axis=1)
    out = plots.plot_positions(tmp_path / 'p.png', t_ref, ref, t, meas, title='run 1')
    assert out == tmp_path / 'p.png'
    fig, = figures
    axes = fig.get_axes()
    assert len(axes) == 2 and axes[0].get_title() == 'run 1'
    for j, ax in enumerate(axes):
        ref_line, meas_line = ax.get_lines()
        # a post step: the reference holds each value until the next time
        assert ref_line.get_drawstyle() == 'steps-post' and ref_line.get_linestyle() == '--'
        np.testing.assert_array_equal(ref_line.get_xdata(), t_ref)
        np.testing.assert_array_equal(ref_line.get_ydata(), ref[:, j])
        np.testing.assert_array_equal(meas_line.get_xdata(), t)
        np.testing.assert_array_equal(meas_line.get_ydata(), meas[:, j])
        assert 'desired' in ref_line.get_label() and 'measured' in meas_line.get_label()
        assert 'pixels' in ax.get_ylabel()
    assert axes[1].get_xlabel() == 'time [s]'
    img = mpimg.imread(out)
    assert img.shape[:2] == (round(5.5 * 110), 8 * 110)
    assert colour_fraction(out, C0) > 5e-4           # the measured curves are drawn


def test_given_errors_then_fig_13_has_one_red_curve_per_axis_and_a_zero_line(tmp_path, figures):
    t = np.linspace(0.0, 2.0, 201)
    err = np.stack([np.exp(-t) * 16, -np.exp(-2 * t) * 16], axis=1)
    out = plots.plot_errors(tmp_path / 'e.png', t, err)
    fig, = figures
    for j, ax in enumerate(fig.get_axes()):
        curve, zero = ax.get_lines()
        np.testing.assert_array_equal(curve.get_ydata(), err[:, j])
        np.testing.assert_array_equal(zero.get_ydata(), [0.0, 0.0])
        assert ax.get_title() == ''
        # the axis range covers the data
        lo, hi = ax.get_ylim()
        assert lo <= err[:, j].min() and hi >= err[:, j].max()
    assert colour_fraction(out, C3) > 5e-4 and colour_fraction(out, C0) == 0.0


def test_given_three_torques_then_three_labelled_curves(tmp_path, figures):
    t = np.linspace(0.0, 1.0, 11)
    tau = np.stack([t, -t, 0.5 * t], axis=1)
    out = plots.plot_torques(tmp_path / 't.png', t, tau, title='tau')
    fig, = figures
    ax, = fig.get_axes()
    lines = ax.get_lines()
    assert [ln.get_label() for ln in lines] == ['$\\tau_1$', '$\\tau_2$', '$\\tau_3$']
    for j, ln in enumerate(lines):
        np.testing.assert_array_equal(ln.get_ydata(), tau[:, j])
    assert ax.get_ylabel() == 'torque [N m]'
    assert mpimg.imread(out).shape[:2] == (round(3.2 * 110), 8 * 110)
