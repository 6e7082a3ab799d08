"""The regime-map figures: the impact-class panel shows each member's class on its grid cell, failed members blank,
and names the classes on its colour bar (the one drawing that plot_regime_map and the scripts share)."""

import numpy as np

import rattlejax as rj


def _regime_map():
    eta = np.array([2.0, 8.0, 16.0])
    zeta = np.array([1e-3, 1e-2, 1e-1, 1.0])  # log-spaced: a log axis
    classes = np.array([[0, 1, 2, 1], [2, 2, 0, 1], [1, 0, 0, 2]])
    success = np.ones(classes.shape, bool)
    success[1, 2] = False
    ones = np.ones(classes.shape)
    return rj.RegimeMap("eta", eta, "zeta", zeta, classes, ones, ones, ones, ones, success)


def test_impact_class_panel_shows_every_member_on_its_cell(tmp_path):
    rm = _regime_map()
    ax = rj.plot_impact_class(rm, path=tmp_path / "classes.png")
    assert (tmp_path / "classes.png").stat().st_size > 2_000
    mesh = ax.collections[0]
    shown = np.ma.masked_invalid(np.asarray(mesh.get_array(), dtype=float)).reshape(rm.impact_class.shape)
    # rows along eta (vertical), columns along zeta (horizontal): the member's own class, the failed one blank
    np.testing.assert_array_equal(shown.mask, ~rm.success)
    np.testing.assert_array_equal(shown[rm.success], rm.impact_class[rm.success])
    assert ax.get_xscale() == "log" and ax.get_yscale() == "linear"
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("zeta", "eta")
    bar = ax.figure.axes[-1]
    assert [t.get_text() for t in bar.get_yticklabels()] == list(rj.IMPACT_CLASSES)
    # the three classes get three distinct colours
    rgba = mesh.cmap(mesh.norm(np.arange(len(rj.IMPACT_CLASSES))))
    assert len({tuple(c) for c in np.round(rgba, 6)}) == len(rj.IMPACT_CLASSES)


def test_regime_map_figure_draws_the_impact_class_panel():
    from matplotlib.figure import Figure

    rm = _regime_map()
    axes = Figure(figsize=(15, 4)).subplots(1, 3)
    rj.plot_regime_map(rm, axes=axes)
    assert [ax.get_title() for ax in axes] == ["impact class", "period [mesh periods] (0 = aperiodic)",
                                               "RMS dynamic force"]
    shown = np.asarray(axes[0].collections[0].get_array(), dtype=float).reshape(rm.impact_class.shape)
    np.testing.assert_array_equal(shown[rm.success], rm.impact_class[rm.success])


def _panel_labels(ax):
    return [t.get_text() for t in ax.figure.axes[-1].get_yticklabels()]


def test_period_panel_names_each_period_that_occurs_and_blanks_failed_members():
    from matplotlib.figure import Figure

    rm = _regime_map()
    period = np.array([[0, 1, 2, 1], [4, 4, 7, 1], [2, 0, 0, 4]])
    rm = rj.RegimeMap(rm.x_param, rm.x_values, rm.y_param, rm.y_values, rm.impact_class, period, rm.rms_force,
                      rm.impact_rate, rm.back_impact_rate, rm.success)
    fig = Figure(figsize=(15, 4))
    axes = fig.subplots(1, 3)
    rj.plot_regime_map(rm, axes=axes)
    # the failed member's period (7) is not offered on the colour bar
    bar = fig.axes[4]  # colour bars follow the three panels: impact class, period, force
    assert [t.get_text() for t in bar.get_yticklabels()] == ["aperiodic", "1", "2", "4"]
    mesh = axes[1].collections[0]
    shown = np.ma.masked_invalid(np.asarray(mesh.get_array(), dtype=float)).reshape(period.shape)
    np.testing.assert_array_equal(shown.mask, ~rm.success)
    # each member's colour is the one its tick names
    names = np.array(["aperiodic", "1", "2", "4"])
    label = {0: "aperiodic", 1: "1", 2: "2", 4: "4"}
    for i, j in zip(*np.nonzero(rm.success)):
        assert names[int(shown[i, j])] == label[int(period[i, j])]
    rgba = mesh.cmap(mesh.norm(np.arange(4)))
    assert len({tuple(c) for c in np.round(rgba, 6)}) == 4


def test_period_panel_of_a_map_with_every_member_aperiodic_has_one_named_colour():
    from matplotlib.figure import Figure

    rm = _regime_map()
    rm = rj.RegimeMap(rm.x_param, rm.x_values, rm.y_param, rm.y_values, rm.impact_class,
                      np.zeros(rm.impact_class.shape), rm.rms_force, rm.impact_rate, rm.back_impact_rate, rm.success)
    fig = Figure(figsize=(15, 4))
    rj.plot_regime_map(rm, axes=fig.subplots(1, 3))
    assert [t.get_text() for t in fig.axes[4].get_yticklabels()] == ["aperiodic"]


def test_grid_axes_log_for_a_grid_even_in_log_and_no_cells_at_negative_values():
    from rattlejax._analysis.plots import _log_spaced, cell_edges

    # the reproduce regime map's zeta grid: not geometric, but far more even in log (spacings 2.3, 1.1, 1.2) than
    # in zeta (0.009, 0.02, 0.07), over a factor of 100
    assert _log_spaced([1e-3, 1e-2, 3e-2, 1e-1]) and _log_spaced(np.geomspace(1.0, 2.0, 5))
    # evenly spaced values stay linear, whatever their span; as do uneven ones that are more even than their logs
    assert not _log_spaced(np.linspace(2.0, 24.0, 12)) and not _log_spaced([2.0, 14.0, 24.0])
    assert not _log_spaced([0.0, 1.0, 10.0]) and not _log_spaced([1.0, 10.0])
    # the first cell of a backlash grid [2, 14, 24] would reach -4 if mirrored: it starts at 0
    np.testing.assert_allclose(cell_edges(np.array([2.0, 14.0, 24.0]), False), [0.0, 8.0, 19.0, 29.0])
    np.testing.assert_allclose(cell_edges(np.array([-2.0, 2.0]), False), [-4.0, 0.0, 4.0])  # negatives kept


def test_axis_labels_carry_each_parameters_unit():
    from rattlejax._models.path_units import axis_label

    assert axis_label("backlash", False) == "backlash [m]" and axis_label("clutch.hysteresis", False) == \
        "clutch.hysteresis [N m]"
    assert axis_label("eta", True) == "eta [x_st]" and axis_label("zeta", True) == "zeta"  # a ratio: no unit
    assert axis_label("no.such.path", False) == "no.such.path"
