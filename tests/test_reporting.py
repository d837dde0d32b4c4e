import json

import numpy as np
import pytest

from torchrl_fpo.reporting import (
    format_markdown,
    load_runs,
    moving_average,
    plot_learning_curves,
    plot_psi_mean,
    quartiles,
    results_table,
)


def test_quartiles_by_hand():
    # 1..9: positions (n-1)·p → Q1 = 3, median = 5, Q3 = 7
    assert quartiles(range(1, 10)) == (3.0, 5.0, 7.0)
    # 1, 2, 3, 4: Q1 at 0.75 → 1.75, median 2.5, Q3 at 2.25 → 3.25
    assert quartiles([4, 1, 3, 2]) == (1.75, 2.5, 3.25)
    with pytest.raises(ValueError, match="at least one"):
        quartiles([])


def test_table_and_plot(tmp_path, fake_run):
    for s, f in enumerate([1.0, 2.0, 3.0, 4.0, 5.0]):
        fake_run(tmp_path, "naive", s, [0, f], final=f, mean_action=f + 1)
    fake_run(tmp_path, "random", 0, [1, 7], mean_action=8.0)
    runs = load_runs(tmp_path)
    assert len(runs) == 6 and runs[0]["metrics"][1]["J"] in (1.0, 2.0, 3.0, 4.0, 5.0, 7.0)
    table = {r["method"]: r for r in results_table(runs)}
    assert (table["naive"]["q1"], table["naive"]["median"], table["naive"]["q3"]) == (2.0, 3.0, 4.0)
    assert table["naive"]["seeds"] == 5 and table["naive"]["mean_action_median"] == 4.0
    md = format_markdown(list(table.values()), {"naive": "a / b / c"})
    assert "| naive | 5 | 2.0 / 3.0 / 4.0 | 4.0 | 2 | 10 | a / b / c |" in md
    assert "| random | 1 | 7.0 / 7.0 / 7.0 |" in md and md.count("\n") == 3
    assert "wall s / run" in md  # the fake runs have no train_wall_s
    for r in runs:  # a resumed run: its training time over every segment, not its last process's wall time
        r["train_wall_s"] = 100.0 + r["seed"]
    md = format_markdown(results_table(runs))
    assert "training s / run" in md and "| naive | 5 | 2.0 / 3.0 / 4.0 | 4.0 | 2 | 102 |" in md
    png = plot_learning_curves(runs, tmp_path / "curves.png")
    assert png.stat().st_size > 5000 and png.read_bytes()[:4] == b"\x89PNG"


def test_curves_skip_iterations_without_an_estimate(tmp_path, fake_run):
    from torchrl_fpo.reporting import metric_curves

    fake_run(tmp_path, "naive", 0, ["nan", 2.0, "nan", 4.0], final=1.0)
    fake_run(tmp_path, "naive", 1, ["nan", 3.0, "nan", 5.0], final=1.0)
    fake_run(tmp_path, "fpo_ucb_s", 0, [1.0, 2.0, 3.0, 4.0], final=1.0)
    curves = metric_curves(load_runs(tmp_path), "iteration", "J")
    xs, ys = curves["naive"]
    assert xs.tolist() == [2, 4] and ys.tolist() == [[2.0, 4.0], [3.0, 5.0]]
    assert curves["fpo_ucb_s"][0].tolist() == [1, 2, 3, 4]
    assert plot_learning_curves(load_runs(tmp_path), tmp_path / "c.png").stat().st_size > 5000


def test_per_theta_table():
    from torchrl_fpo.reporting import per_theta_markdown

    runs = [
        {
            "method": "naive",
            "final_R_theta_2": 1.0,
            "final_len_theta_2": 500.0,
            "final_v_theta_2": 2.0,
            "final_R_theta_4": -10.0,
            "final_len_theta_4": 500.0,
            "final_v_theta_4": 2.5,
        },
        {
            "method": "naive",
            "final_R_theta_2": 3.0,
            "final_len_theta_2": 400.0,
            "final_v_theta_2": 1.0,
            "final_R_theta_4": -20.0,
            "final_len_theta_4": 300.0,
            "final_v_theta_4": 1.5,
        },
        {
            "method": "enum",
            "final_R_theta_2": 5.0,
            "final_len_theta_2": 10.0,
            "final_R_theta_4": 6.0,
            "final_len_theta_4": 20.0,
        },
    ]
    md = per_theta_markdown(runs).splitlines()
    assert md[0] == (
        "| method | seeds | return at θ = 2 | episode length at θ = 2 | forward velocity at θ = 2 | "
        "return at θ = 4 | episode length at θ = 4 | forward velocity at θ = 4 |"
    )
    assert md[2] == "| enum | 1 | 5.0 | 10.0 | – | 6.0 | 20.0 | – |"
    assert md[3] == "| naive | 2 | 2.0 | 450.0 | 1.5 | -15.0 | 400.0 | 2.0 |"
    assert per_theta_markdown([{"method": "naive", "final_J": 1.0}]) == ""
    head = per_theta_markdown(
        [{"method": "a", "final_R_theta_m0p5": 1.0, "final_R_theta_10": 2.0, "final_R_theta_2": 3.0}]
    ).splitlines()
    assert head[0] == "| method | seeds | return at θ = -0.5 | return at θ = 2 | return at θ = 10 |"  # by value
    assert head[2] == "| a | 1 | 1.0 | 3.0 | 2.0 |"


def test_moving_average_against_a_loop():
    import numpy as np

    ys = np.random.default_rng(0).normal(size=(3, 20))
    out = moving_average(ys, 4)
    ref = np.array([[ys[r, i - 3 : i + 1].mean() for i in range(3, 20)] for r in range(3)])
    assert out.shape == (3, 17) and np.allclose(out, ref)
    assert np.allclose(moving_average(ys, 1), ys)
    with pytest.raises(ValueError, match="window"):
        moving_average(ys, 0)
    with pytest.raises(ValueError, match="longer"):
        moving_average(ys, 21)


def test_psi_plot_smooths_and_survives_short_runs(tmp_path):
    runs = [{"method": "m", "metrics": [{"psi_p1": 0.1 * i} for i in range(5)]}]
    for smooth in (1, 3, 10):  # a window longer than the run falls back to the run's length
        path = plot_psi_mean(runs, tmp_path / f"psi{smooth}.png", lambda row: row["psi_p1"], 0.05, smooth=smooth)
        assert path.stat().st_size > 0
    # a method whose only run has no metrics rows yet (a run just started) is left out, not a min() of nothing
    path = plot_psi_mean(
        [*runs, {"method": "new", "metrics": []}], tmp_path / "psi_new.png", lambda row: row["psi_p1"], 0.05
    )
    assert path.stat().st_size > 0


def test_an_unfinished_run_is_listed_not_tabled(tmp_path):
    import yaml

    from torchrl_fpo.reporting import experiment_readme, unfinished_runs

    d = tmp_path / "runs" / "naive" / "seed3"
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(yaml.safe_dump({"method": {"name": "naive"}, "seed": 3, "iterations": 500}))
    (d / "metrics.csv").write_text("iteration,J\n1,2.0\n2,3.0\n")
    (tmp_path / "runs" / "naive" / "seed3" / ".hydra").mkdir()
    (tmp_path / "runs" / "naive" / "seed3" / ".hydra" / "config.yaml").write_text("x: 1\n")
    unfinished = unfinished_runs(tmp_path / "runs")
    assert unfinished == [{"method": "naive", "seed": 3, "iterations_done": 2, "iterations": 500, "path": str(d)}]
    page = experiment_readme("T", [], "| table |", ["python recipes/sweep.py ..."], unfinished, about="What it is.")
    assert "- naive seed 3: 2 of 500 iterations" in page and page.startswith("# T") and "What it is." in page
    page = experiment_readme("T", [], "| table |", [], [], images=["a.png", "b.png"], captions={"b.png": "Under b."})
    assert "![a.png](a.png)\n\n![b.png](b.png)\n\nUnder b.\n" in page and page.count("Under b.") == 1


def test_runs_of_other_settings_are_labelled_apart_and_set_aside_folders_skipped(tmp_path):
    """A multirun over trpo.max_kl: one row per setting, not one pooled row; a seed twice in one setting is an
    error; a folder resume=never set aside is not a run."""
    from torchrl_fpo.reporting import label_variants, load_runs, results_table

    def write(folder, seed, max_kl, final_j):
        folder.mkdir(parents=True)
        config = {
            "seed": seed,
            "threads": 1,
            "trpo": {"max_kl": max_kl},
            "method": {"name": "naive"},
            "env": {"name": "cliff_walker"},
            "output_dir": str(folder),
        }
        (folder / "summary.json").write_text(
            json.dumps(
                {
                    "env": "cliff_walker",
                    "method": "naive",
                    "seed": seed,
                    "iterations": 2,
                    "env_steps": 10,
                    "final_J": final_j,
                    "wall_s": 1.0,
                    "config": config,
                }
            )
        )

    for seed in (0, 1):
        write(tmp_path / "runs" / "naive" / f"seed{seed}" / "max_kl=0.01", seed, 0.01, 1.0 + seed)
        write(tmp_path / "runs" / "naive" / f"seed{seed}" / "max_kl=0.02", seed, 0.02, 10.0 + seed)
    write(tmp_path / "runs" / "naive" / "seed0" / "max_kl=0.01.old-20261216", 0, 0.01, 99.0)
    runs = label_variants(load_runs(tmp_path))
    assert len(runs) == 4
    table = {row["method"]: row for row in results_table(runs)}
    assert set(table) == {"naive[max_kl=0.01]", "naive[max_kl=0.02]"}
    assert table["naive[max_kl=0.01]"]["median"] == 1.5 and table["naive[max_kl=0.02]"]["seeds"] == 2
    write(tmp_path / "runs" / "copy", 1, 0.02, 11.0)
    with pytest.raises(ValueError, match=r"two runs of naive\[max_kl=0.02\] with seed 1"):
        label_variants(load_runs(tmp_path))


def test_paired_comparison_seed_for_seed():
    from torchrl_fpo.reporting import paired_comparison_markdown

    def run(method, seed, j):
        return {"method": method, "seed": seed, "final_J": j, "path": f"{method}/{seed}"}

    ours = [run("naive", 0, 300.0), run("naive", 1, 200.0), run("naive", 2, 100.0), run("fpo", 0, 470.0)]
    ref = [run("naive", 0, 280.0), run("naive", 1, 290.0), run("random", 0, 1.0)]
    md = paired_comparison_markdown(ours, ref, "new", "old")
    rows = [line for line in md.splitlines() if line.startswith("| naive")]
    # shared seeds 0, 1: medians 250 and 285, differences +20 and -90 -> median -35
    assert rows == ["| naive | 2 | 250.0 | 285.0 | -35.0 | 0: 300.0 / 280.0; 1: 200.0 / 290.0 |"]
    assert "fpo" not in md.split("Seeds in one set only")[0]
    assert "Seeds in one set only: naive seed 2 (new)." in md
    assert "Methods only in new: fpo." in md and "Methods only in old: random." in md
    assert paired_comparison_markdown(ours, [run("random", 0, 1.0)], "new", "old") == ""
    with pytest.raises(ValueError, match="two runs of naive seed 0"):
        paired_comparison_markdown(ours + [run("naive", 0, 1.0)], ref, "new", "old")


def test_curves_are_drawn_where_every_method_estimated_j(tmp_path, fake_run):
    """FPO estimates J every iteration, a baseline every 5th: both curves at iterations 5, 10, ..., the values as
    logged; curves already on one grid are left alone, and so are curves sharing fewer than two iterations."""
    from torchrl_fpo.reporting import common_iterations, every_label, metric_curves

    fpo = [float(i) for i in range(1, 21)]
    sparse = ["nan" if i % 5 else float(10 * i) for i in range(1, 21)]
    fake_run(tmp_path, "fpo_ucb_s", 0, fpo)
    fake_run(tmp_path, "fpo_ucb_s", 1, [v + 1 for v in fpo])
    fake_run(tmp_path, "naive", 0, sparse)
    curves, note = common_iterations(metric_curves(load_runs(tmp_path), "iteration", "J"))
    assert curves["fpo_ucb_s"][0].tolist() == curves["naive"][0].tolist() == [5, 10, 15, 20]
    assert curves["fpo_ucb_s"][1].tolist() == [[5, 10, 15, 20], [6, 11, 16, 21]]
    assert curves["naive"][1].tolist() == [[50, 100, 150, 200]]
    assert note == "J drawn at every 5th iteration: where every method estimated it"
    only = {"fpo_ucb_s": curves["fpo_ucb_s"]}
    assert common_iterations(only) == (only, "")  # one method, or a shared grid: unchanged
    assert common_iterations(curves)[1] == ""
    apart = {"a": (np.array([1, 3]), np.array([[1.0, 2.0]])), "b": (np.array([2, 3, 4]), np.array([[1.0, 2, 3]]))}
    assert common_iterations(apart) == (apart, "")  # one shared iteration: drawn as logged
    uneven = {"a": (np.arange(1, 11), np.ones((1, 10))), "b": (np.array([2, 3, 7]), np.ones((1, 3)))}
    assert common_iterations(uneven)[1] == "J drawn at 3 iterations: where every method estimated it"
    assert [every_label(k) for k in (1, 2, 3, 4, 10, 11, 12, 21, 22, 112)] == [
        "every iteration",
        "every 2nd iteration",
        "every 3rd iteration",
        "every 4th iteration",
        "every 10th iteration",
        "every 11th iteration",
        "every 12th iteration",
        "every 21st iteration",
        "every 22nd iteration",
        "every 112th iteration",
    ]
    assert plot_learning_curves(load_runs(tmp_path), tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_every_series_gets_its_own_colour_and_line_style(tmp_path, fake_run):
    """Eleven methods (the cliff walker's table): no two curves alike, where the default cycle repeats its first
    colour on the eleventh; the legend moves beside the axes, so the figure is wider."""
    from PIL import Image

    from torchrl_fpo.reporting import LEGEND_INSIDE_MAX, series_styles

    styles = series_styles(40)
    assert len(set(styles)) == 40 and styles[0] == (styles[10][0], "-") and styles[10][1] == "--"
    assert series_styles(0) == []
    with pytest.raises(ValueError, match=r"n must be an int in \[0, 40\], got 41"):
        series_styles(41)
    for i in range(11):
        fake_run(tmp_path / "many", f"method_{i:02d}", 0, [1.0 + i, 2.0 + i])
    for i in range(LEGEND_INSIDE_MAX):
        fake_run(tmp_path / "few", f"method_{i:02d}", 0, [1.0 + i, 2.0 + i])
    wide = Image.open(plot_learning_curves(load_runs(tmp_path / "many"), tmp_path / "many.png")).size
    narrow = Image.open(plot_learning_curves(load_runs(tmp_path / "few"), tmp_path / "few.png")).size
    assert wide[1] == narrow[1] and wide[0] > narrow[0]


@pytest.mark.parametrize(
    "text,message",
    [
        ("iteration,J\n1,2.0\n2,abc\n", r"metrics\.csv, line 3, column 'J': 'abc' is not a number"),
        ("iteration,J\n1,2.0,7\n", r"metrics\.csv, line 2: 3 cells for the header's 2 columns"),
        ("iteration,J\n1\n", r"metrics\.csv, line 2: no cell for the columns \['J'\]"),
    ],
)
def test_a_hand_edited_metrics_file_is_named_with_its_line(tmp_path, fake_run, text, message):
    from torchrl_fpo.reporting import load_runs

    run = fake_run(tmp_path, "naive", 0, [1.0, 2.0])
    (run / "metrics.csv").write_text(text)
    with pytest.raises(ValueError, match=message):
        load_runs(tmp_path)
    (run / "metrics.csv").write_text("iteration,J\n1,2.0\n2,\n")
    assert load_runs(tmp_path)[0]["metrics"][1]["J"] != load_runs(tmp_path)[0]["metrics"][1]["J"]  # empty: NaN


def test_the_velocity_caption_names_the_release_it_simulated_with_and_the_runs_other_ones():
    from torchrl_fpo.reporting.pages import VELOCITY_CAPTION, velocity_caption

    def run(release):
        return {"provenance": {"versions": {"mujoco": release}}} if release else {}

    same = velocity_caption([run("4.2.0"), run("4.2.0")], "4.2.0")
    assert same == VELOCITY_CAPTION[:-1] + " (simulated with mujoco 4.2.0)."
    assert velocity_caption([run(None)], "4.2.0") == same  # a run that names no release: nothing to compare
    other = velocity_caption([run("4.0.1"), run("4.2.0")], "4.2.0")
    assert other.startswith(same) and "trained with mujoco 4.0.1, 4.2.0" in other and "under 4.2.0" in other
