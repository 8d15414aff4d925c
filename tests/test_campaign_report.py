"""A campaign's report.png is readable for any grid: a group per combination of the swept
axes, a colour per controller with a legend, slip RMS on a log axis, and no two labels
drawn over each other."""

import itertools

import pytest

from sil_harness.campaign_report import ROW_IN, report_figure


def grid_rows(axes: dict, controllers=("nffc+pd", "pd")) -> list[dict]:
    rows = []
    for n, (mode, combo) in enumerate(itertools.product(controllers, itertools.product(*axes.values()))):
        rms = 0.0008 if mode == "nffc+pd" else 0.11  # two decades apart, as NFFC+PD and PD are (README)
        rows.append({"id": f"r{n}", "label": mode, "kind": "experiment", "controller": mode, "result": "STOPPED",
                     "slip_rms_mean": str(rms * (1 + 0.01 * n)), "pd_share_mean": "0.03" if mode != "pd" else "1.0",
                     "chatter_mean_nm": "0.2", "stop_distance_ratio": str(1.0 + 0.001 * (n % 7)),
                     "retried": "False", "hil.controller.mode": mode,
                     **{k: str(v) for k, v in zip(axes, combo, strict=True)}})
    return rows


def overlaps(boxes) -> list:
    return [(a, b) for a, b in itertools.combinations(boxes, 2) if a[1].overlaps(b[1])]


@pytest.mark.parametrize("axes", [
    {"hil.controller.kp_nm": [40.0, 60.0]},
    {"hil.controller.kd_nms": [0.4, 0.5, 0.7], "hil.controller.nffc.learning.delta": [3.0, 4.0, 6.0],
     "hil.controller.nffc.learning.weight_rate": [150, 200, 300],
     "hil.controller.lag_compensation.closed_lag_s": [0.016, 0.024, 0.032]},  # hil_tuning's 81
])
def test_every_run_is_a_bar_coloured_by_controller_with_no_label_over_another(axes):
    rows = grid_rows(axes)
    fig = report_figure(rows, "grid")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    groups = len(rows) // 2
    assert fig.get_size_inches()[1] >= ROW_IN * len(rows)  # the figure grows with the runs
    for ax in fig.axes:
        labels = [t for t in ax.get_yticklabels() + ax.get_xticklabels(which="both") if t.get_text()]
        assert not overlaps([(t.get_text(), t.get_window_extent(renderer)) for t in labels]), ax.get_title()
    slip = fig.axes[0]
    assert slip.get_xscale() == "log" and len(slip.get_yticklabels()) == groups
    colours = {tuple(bar.get_facecolor()) for bar in slip.patches}
    assert len(colours) == 2  # one colour per controller ...
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["nffc+pd", "pd"]  # ... named in the legend
    assert "kp_nm=40.0" in slip.get_yticklabels()[0].get_text() or "kd_nms=0.4" in slip.get_yticklabels()[0].get_text()
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_runs_labelled_by_scenario_are_grouped_by_it_not_by_what_the_scenarios_set():
    rows = []
    for scenario, overrides in (("nominal", {}), ("snow", {"emulator.rig.road_after": "compact_snow"}),
                                ("lossy", {"emulator.faults.drop_rx": "0.05"})):
        for mode in ("nffc+pd", "pd"):
            row = grid_rows({}, controllers=(mode,))[0]
            rows.append({**row, "label": scenario, "emulator.rig.road_after": "", "emulator.faults.drop_rx": "",
                         **overrides})
    fig = report_figure(rows, "compare")
    assert [t.get_text() for t in fig.axes[0].get_yticklabels()] == ["nominal", "snow", "lossy"]
    import matplotlib.pyplot as plt
    plt.close(fig)
