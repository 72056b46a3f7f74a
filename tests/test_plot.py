"""plot.py on synthetic runs: the Fig. 2 lines are the seed means on a common env-step grid, the bands are
mean +- std, every task and metric gets a panel, and the CLI writes a PNG (or refuses an empty folder)."""
import os
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors as mcolors
import matplotlib.pyplot as plt
import numpy as np
import pytest

from minizero import plot
from minizero.train import LOG_FIELDS

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def write_run(path, steps, success, ret):
    """A progress.csv in train.py's columns (unused columns left empty, as train.py leaves them)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    lines = [",".join(LOG_FIELDS)]
    for s, p, r in zip(steps, success, ret):
        row = {"env_steps": s, "success_rate": p, "mean_return": r}
        lines.append(",".join(str(row.get(f, "")) for f in LOG_FIELDS))
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


@pytest.fixture
def results(tmp_path):
    """2 methods x 2 seeds on ObjectReaching (seeds evaluated at different steps), 1 method on Shapes2D."""
    rng = np.random.default_rng(0)
    runs = {}
    for method, offset in (("objectzero", 0.2), ("ocrl", 0.0)):
        for seed, (start, stop, n) in enumerate([(0, 1000, 11), (50, 1100, 8)]):
            steps = np.linspace(start, stop, n).round()
            succ = np.clip(steps / 1500 + offset + rng.uniform(-0.05, 0.05, n), 0, 1).round(4)
            ret = (2 * succ + rng.normal(0, 0.1, n)).round(4)
            write_run(tmp_path / "ObjectReaching" / method / f"seed{seed}.csv", steps.astype(int), succ, ret)
            runs[method, seed] = (steps, succ, ret)
    # train.py's own layout: <method>/seed<k>/progress.csv
    write_run(tmp_path / "Shapes2D" / "objectzero" / "seed0" / "progress.csv", [0, 100, 200], [0.0, 0.5, 1.0],
              [-1.0, 0.0, 1.0])
    return tmp_path, runs


def test_load_results_finds_both_layouts_in_legend_order(results):
    root, _ = results
    res = plot.load_results(str(root))
    assert list(res) == ["ObjectReaching", "Shapes2D"]  # ENV_ORDER
    assert list(res["ObjectReaching"]) == ["objectzero", "ocrl"]  # METHOD_ORDER
    assert [r["seed"] for r in res["ObjectReaching"]["ocrl"]] == [0, 1]
    assert np.isnan(res["Shapes2D"]["objectzero"][0]["loss_total"]).all()  # empty cells -> NaN
    assert plot.load_results(str(root / "nothing")) == {}


def test_mean_curve_is_the_mean_of_the_seeds_on_the_grid(results):
    root, runs = results
    named = plot.figure2(plot.load_results(str(root)), num=50)  # the legend names the folders by METHOD_LABELS
    assert {ln.get_label().rsplit(" (", 1)[0] for ln in named.axes[0].get_lines()} == \
        {plot.METHOD_LABELS["objectzero"], plot.METHOD_LABELS["ocrl"]}
    fig = plot.figure2(plot.load_results(str(root)), num=50, labels={})  # labels={}: the folder names themselves
    axes = np.array(fig.axes).reshape(2, 2)  # rows: success, return; columns: tasks
    assert [ax.get_title() for ax in axes[0]] == ["ObjectReaching", "Shapes2D"]
    for row, (key, col) in enumerate([("success_rate", 1), ("mean_return", 2)]):
        ax = axes[row, 0]
        lines = {ln.get_label().split(" ")[0]: ln for ln in ax.get_lines()}
        assert sorted(lines) == ["objectzero", "ocrl"] and len(ax.collections) == 2
        for (method, line), band in zip(lines.items(), ax.collections):  # plotted in the same order
            x, y = line.get_xdata(), line.get_ydata()
            assert x[0] == 50 and x[-1] == 1000 and len(x) == 50  # only where both seeds have data
            seeds = np.stack([np.interp(x, runs[method, s][0], runs[method, s][col]) for s in (0, 1)])
            np.testing.assert_allclose(y, seeds.mean(0))
            std = seeds.std(0)
            assert std.max() > 0  # the seeds differ, so the band has width
            ys = band.get_paths()[0].vertices[:, 1]  # the shaded band spans mean - std .. mean + std
            np.testing.assert_allclose([ys.min(), ys.max()], [(y - std).min(), (y + std).max()])
    # one method on Shapes2D, with one seed: the line is that seed and the band has no width
    line = axes[0, 1].get_lines()[0]
    np.testing.assert_allclose(np.interp([0, 100, 200], line.get_xdata(), line.get_ydata()), [0.0, 0.5, 1.0])
    plt.close(fig)


def test_same_method_same_colour_in_every_panel(results):
    root, _ = results
    fig = plot.figure2(plot.load_results(str(root)))
    colours = {}
    for ax in fig.axes:
        for ln in ax.get_lines():
            colours.setdefault(ln.get_label().split(" ")[0], set()).add(ln.get_color())
    assert all(len(c) == 1 for c in colours.values()) and len({c.pop() for c in colours.values()}) == 2
    plt.close(fig)


@pytest.mark.parametrize("n", [8, 12, 25])
def test_every_method_gets_its_own_colour(tmp_path, n):
    """More methods than tab10 (the README's figure plots 12) or tab20 (notebook 03 plots every run) has colours:
    none may share one, nor look like the random policy's dashed line (tab10's eighth colour is a grey)."""
    for i in range(n):
        write_run(tmp_path / "Shapes2D" / f"method{i:02d}" / "seed0.csv", [0, 100], [0.0, 0.01 * i], [0.0, i])
    fig = plot.figure2(plot.load_results(str(tmp_path)), reference={"Shapes2D": {"success_rate": 0.5}})
    lines = fig.axes[0].get_lines()
    ref = [mcolors.to_rgb(ln.get_color()) for ln in lines if ln.get_label() == "random policy"]
    colours = {ln.get_label().split(" ")[0]: ln.get_color() for ln in lines if ln.get_label() != "random policy"}
    assert len(colours) == n and len({tuple(c) for c in colours.values()}) == n
    assert len(ref) == 1 and min(np.linalg.norm(np.subtract(mcolors.to_rgb(c), ref[0])) for c in colours.values()) > 0.15
    assert fig.axes[0].get_legend() is None and fig.axes[1].get_legend() is not None  # so many: below the column
    plt.close(fig)


def test_reference_is_a_dashed_line_at_its_level_in_its_tasks_panels_only(results):
    root, _ = results
    fig = plot.figure2(plot.load_results(str(root)), reference={"ObjectReaching": {"success_rate": 0.25,
                                                                                    "mean_return": -0.5}})
    axes = np.array(fig.axes).reshape(2, 2)
    for ax, level in ((axes[0, 0], 0.25), (axes[1, 0], -0.5)):
        ref = [ln for ln in ax.get_lines() if ln.get_label() == "random policy"]
        assert len(ref) == 1 and ref[0].get_linestyle() == "--"
        np.testing.assert_allclose(ref[0].get_ydata(), level)
    assert "random policy" in [t.get_text() for t in axes[0, 0].get_legend().get_texts()]
    assert not [ln for ax in axes[:, 1] for ln in ax.get_lines() if ln.get_label() == "random policy"]
    plt.close(fig)


def test_labels_rename_methods_and_one_name_keeps_one_colour(results):
    root, _ = results
    res = plot.load_results(str(root))
    res["Shapes2D"] = {"ocrl-other": res["Shapes2D"]["objectzero"]}  # another folder, to be given ocrl's name
    fig = plot.figure2(res, labels={"ocrl": "PPO", "ocrl-other": "PPO"})
    legend = {ax.get_title(): [ln.get_label() for ln in ax.get_lines()] for ax in fig.axes[:2]}
    assert legend == {"ObjectReaching": ["objectzero (2 seeds)", "PPO (2 seeds)"], "Shapes2D": ["PPO (1 seed)"]}
    ppo = {ln.get_color() for ax in fig.axes for ln in ax.get_lines() if ln.get_label().startswith("PPO")}
    assert len(ppo) == 1
    plt.close(fig)
    with pytest.raises(SystemExit, match="METHOD=NAME"):
        plot.main(["--results", str(root), "--labels", "ocrl:PPO"])


def test_several_results_folders_merge(results, tmp_path):
    """A second folder (as data/results/grid holds PPO's grid points) adds its methods beside the first's."""
    root, _ = results
    write_run(tmp_path / "grid" / "Shapes2D" / "lr0.1" / "seed0.csv", [0, 100], [0.0, 0.2], [-1.0, 0.5])
    res = plot.load_results(str(root), str(tmp_path / "grid"))
    assert list(res["Shapes2D"]) == ["objectzero", "lr0.1"] and list(res["ObjectReaching"]) == ["objectzero", "ocrl"]
    assert plot.load_results(str(tmp_path / "grid"))["Shapes2D"]["lr0.1"][0]["mean_return"][-1] == 0.5


def test_cli_writes_a_png_and_refuses_an_empty_folder(results, tmp_path):
    root, _ = results
    out = tmp_path / "fig" / "fig2.png"
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "plot.py"), "--results", str(root), "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "ObjectReaching: objectzero x2, ocrl x2" in proc.stdout
    (tmp_path / "empty").mkdir()
    proc = subprocess.run(cmd[:3] + [str(tmp_path / "empty"), "--out", str(tmp_path / "x.png")], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "seed<k>.csv" in proc.stderr and not (tmp_path / "x.png").exists()


def test_cli_methods_filter_keeps_matching_runs_and_prints_the_table(results, tmp_path):
    root, _ = results
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "plot.py"), "--results", str(root), "--out",
           str(tmp_path / "f.png"), "--table", "--methods", "oc*"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ObjectReaching: ocrl x2" in proc.stdout and "Shapes2D" not in proc.stdout  # no ocrl run there
    assert "| ObjectReaching | ocrl | 2 |" in proc.stdout and "| objectzero |" not in proc.stdout
    proc = subprocess.run(cmd[:-1] + ["dreamer*"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "--methods ['dreamer*']" in proc.stderr


def test_cli_table_alone_prints_and_draws_no_figure(results, tmp_path):
    root, _ = results
    cmd = [sys.executable, os.path.join(ROOT, "minizero", "plot.py"), "--results", str(root), "--table"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| ObjectReaching | ocrl | 2 |" in proc.stdout and "wrote" not in proc.stdout
    assert not (tmp_path / "data" / "fig2.png").exists()  # the default figure path, relative to cwd
    proc = subprocess.run(cmd[:3] + [str(root)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and (tmp_path / "data" / "fig2.png").read_bytes()[:4] == b"\x89PNG"


def test_a_csv_without_env_steps_is_refused(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("step,loss\n1,2\n")
    with pytest.raises(ValueError, match="env_steps"):
        plot.read_run(str(p))


def test_attention_maps_from_a_checkpoint(tmp_path):
    import torch
    from minizero import slots

    torch.manual_seed(0)
    model = slots.SLATE(slots.SlateConfig(image_size=32, vocab_size=16, num_slots=3, slot_dim=16, mlp_dim=16,
                                          d_model=16, num_layers=1, num_heads=2))
    slots.save_checkpoint(str(tmp_path / "s.pt"), model)
    frames = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    plot.attention_maps(str(tmp_path / "s.pt"), frames, str(tmp_path / "maps.png"))
    img = plt.imread(str(tmp_path / "maps.png"))
    assert img.shape[1] > img.shape[0]  # a row per frame, image + 3 slot columns: wider than tall


def test_results_table_reports_each_seeds_last_evaluation(results):
    root, runs = results
    table = plot.results_table(plot.load_results(str(root))).splitlines()
    assert len(table) == 2 + 3  # header, rule, one row per (task, method)
    row = next(line for line in table if "| ObjectReaching | objectzero |" in line)
    last = np.array([runs["objectzero", s][1][-1] for s in (0, 1)])
    assert f"{last.mean():.2f} +- {last.std():.2f}" in row
    assert "| 2 | 1000-1100 |" in row  # seeds, and their last env steps differ
    assert "| Shapes2D | objectzero | 1 | 200 | 1.00 +- 0.00 | 1.00 +- 0.00 | - |" in table
