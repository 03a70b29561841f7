"""vdx.plot / vdx.plots on hand-written run directories (no training): labels from the config
fields in which runs differ, one curve per grid setting, the cliff walk's reference lines, the
legend below the axes, human axis labels, the nearest --metric for a typo."""

from __future__ import annotations

import json
import os

import pytest

from vdx import config as config_lib
from vdx import logging as log_lib
from vdx import plot, plots


def _run(directory, name="pm", critic_lr=3e-4, sweep=None, per_seed=((0.0, 0.5), (0.2, 1.0)),
         exact=True):
    os.makedirs(directory, exist_ok=True)
    c = config_lib.base_config()
    c.name, c.critic_lr, c.num_seeds = name, critic_lr, len(per_seed[0])
    for k, v in (sweep or {}).items():
        c.sweep[k] = v
    log_lib.write_config(str(directory), c)
    with open(os.path.join(directory, log_lib.METRICS_FILE), "w") as f:
        for step, values in enumerate(per_seed):
            rec = {"step": step * 10, "env_steps": step * 100, "diverged/seeds": [0] * len(values),
                   "eval_exact_success": sum(values) / len(values),
                   "eval_exact_success/seeds": list(values)}
            if exact:
                rec.update(eval_exact_optimum=0.893, eval_exact_cliff_path=0.672)
            f.write(json.dumps(rec) + "\n")
    return str(directory)


def test_labels_from_differing_fields_not_numbers(tmp_path):
    a = _run(tmp_path / "a", critic_lr=3e-4)
    b = _run(tmp_path / "b", critic_lr=1e-3)
    out = plot.main([a, b, "--metric", "eval_exact_success", "--out", str(tmp_path / "c.png")])
    assert out == 0
    with open(tmp_path / "c.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    diffs = plots._differences([a, b])
    assert diffs == ["critic_lr=0.0003", "critic_lr=0.001"]
    # same config twice: the workdir names tell them apart
    c = _run(tmp_path / "seedA")
    d = _run(tmp_path / "seedB")
    captured = []
    original = plots.plot_curves
    plots.plot_curves = lambda curves, *a, **k: captured.append([x.label for x in curves])
    try:
        plots.plot_runs([c, d], str(tmp_path / "x.png"), "eval_exact_success")
        plots.plot_runs([a, b], str(tmp_path / "x.png"), "eval_exact_success")
    finally:
        plots.plot_curves = original
    assert captured == [["pm (seedA)", "pm (seedB)"], ["pm (critic_lr=0.0003)", "pm (critic_lr=0.001)"]]


def test_grid_is_one_curve_per_setting(tmp_path):
    run = _run(tmp_path / "grid", sweep={"critic_lr": [1e-3, 3e-4, 1e-3]},
               per_seed=((0.0, 0.5, 0.2), (0.2, 1.0, 0.4)))
    curves = plots.load_curves(run, "eval_exact_success")
    assert [(c.setting, c.num_seeds) for c in curves] == [("critic_lr=0.001", 2),
                                                         ("critic_lr=0.0003", 1)]
    assert curves[0].mean.tolist() == pytest.approx([0.1, 0.3])  # seeds 0 and 2 only
    assert curves[0].low.tolist() == pytest.approx([0.0, 0.2])
    assert curves[1].mean.tolist() == pytest.approx([0.5, 1.0])


def test_reference_lines_legend_below_and_human_labels(tmp_path):
    run = _run(tmp_path / "cw")
    curves = plots.load_curves(run, "eval_exact_success")
    assert curves[0].references == {"optimal policy": 0.893, "path along the cliff": 0.672}
    fig = plots.figure(curves, "eval_exact_success")
    ax = fig.axes[0]
    levels = sorted(line.get_ydata()[0] for line in ax.get_lines()
                    if line.get_linestyle() in ("--", ":"))
    assert levels == pytest.approx([0.672, 0.893])
    assert ax.get_ylabel() == "success probability of the greedy policy (exact)"
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.y1 <= ax.get_window_extent().y0  # below the axes, off the curves
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts[0] == "pm (2 seeds)" and "optimal policy (0.893)" in texts
    # no reference values in the records: no lines
    plain = plots.load_curves(_run(tmp_path / "pm", exact=False), "eval_exact_success")
    assert plain[0].references is None
    assert plots.metric_label("eval_cliff_path_moves") == "fraction of moves along the cliff"
    assert plots.metric_label("eval_goal_distance") == "evaluation goal distance"


def test_metric_typo_names_the_nearest(tmp_path, capsys):
    run = _run(tmp_path / "cw")
    assert plot.main([run, "--metric", "eval_exact_sucess"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "did you mean eval_exact_success" in err and "accepted:" in err


def _records_run(directory, records, name="pm_vdi", sweep=None):
    os.makedirs(directory, exist_ok=True)
    c = config_lib.base_config()
    c.name, c.num_seeds = name, len(records[0].get("eval_return/seeds", [0]))
    for k, v in (sweep or {}).items():
        c.sweep[k] = v
    log_lib.write_config(str(directory), c)
    with open(os.path.join(directory, log_lib.METRICS_FILE), "w") as f:
        for step, rec in enumerate(records):
            f.write(json.dumps({"step": step * 10, "env_steps": step * 100, **rec}) + "\n")
    return str(directory)


def test_imitation_default_metric_is_what_was_learned(tmp_path):
    """An imitation run's default curve is the return over the demonstrations' return where the
    env has a reward, else the distance to the demonstrated states, never the (0) return."""
    with_reward = _records_run(tmp_path / "hc", [
        {"eval_return": 0.0, "eval_demo_distance": 2.0, "eval_normalized_return": 0.1},
        {"eval_return": 0.0, "eval_demo_distance": 1.0, "eval_normalized_return": 0.4}])
    no_reward = _records_run(tmp_path / "pm", [{"eval_return": 0.0, "eval_demo_distance": 2.0},
                                               {"eval_return": 0.0, "eval_demo_distance": 0.5}])
    rl = _records_run(tmp_path / "td3", [{"eval_return": -3.0}, {"eval_return": -1.0}])
    assert [plots._records(r, None)[1] for r in (with_reward, no_reward, rl)] == [
        "eval_normalized_return", "eval_demo_distance", "eval_return"]
    assert plots.load_curve(no_reward).mean.tolist() == [2.0, 0.5]
    assert plots.metric_label("eval_demo_distance") == "distance to the demonstrated states"


def test_grid_legend_names_settings_and_fits_the_figure(tmp_path):
    """A grid run next to a plain run of the same config: labels name the grid settings, not the
    raw sweep field (`sweep=None critic_lr=[...]`), and the legend is no wider than the figure."""
    grid = _records_run(tmp_path / "grid", [
        {"eval_return": 1.0, "eval_return/seeds": [1.0, 2.0, 3.0]},
        {"eval_return": 2.0, "eval_return/seeds": [2.0, 3.0, 4.0]}],
        name="pointmass_uvd_long_name", sweep={"critic_lr": [1e-4, 3e-4, 1e-3]})
    plain = _records_run(tmp_path / "plain", [
        {"eval_return": 1.0, "eval_return/seeds": [1.0, 1.0, 1.0]},
        {"eval_return": 2.0, "eval_return/seeds": [2.0, 2.0, 2.0]}],
        name="pointmass_uvd_long_name")
    captured = []
    original = plots.plot_curves
    plots.plot_curves = lambda curves, metric, *a, **k: captured.append(curves)
    try:
        plots.plot_runs([grid, plain], str(tmp_path / "x.png"))
    finally:
        plots.plot_curves = original
    curves = captured[0]
    assert [(c.label, c.setting) for c in curves][:3] == [
        ("pointmass_uvd_long_name (grid)", "critic_lr=0.0001"),
        ("pointmass_uvd_long_name (grid)", "critic_lr=0.0003"),
        ("pointmass_uvd_long_name (grid)", "critic_lr=0.001")]
    assert all("sweep" not in c.label for c in curves)
    fig = plots.figure(curves, "eval_return")
    fig.canvas.draw()
    legend = fig.axes[0].get_legend()
    assert legend.get_window_extent().width <= fig.bbox.width
    assert [t.get_text() for t in legend.get_texts()][0] == \
        "pointmass_uvd_long_name (grid), critic_lr=0.0001 (1 seed)"
