"""Figures of the paper's results (§6): Fig. 2 learning curves and Fig. 3/4 attention maps.

Fig. 2 shows success rate and return (each averaged over 30 evaluation episodes) against environment
steps, as mean +- standard deviation over 3 seeds. Seeds are evaluated at different env steps, so each
seed's curve is linearly interpolated onto one common grid first:

    grid = linspace(max_s first_step_s, min_s last_step_s, n)      (only where every seed has data)
    mean(x) = 1/S sum_s y_s(x),   std(x) = sqrt(1/S sum_s (y_s(x) - mean(x))^2)

Runs are read from data/results/<env>/<method>/seed<k>.csv or .../seed<k>/progress.csv (both are
train.py's progress.csv format: env_steps, success_rate, mean_return, ...), e.g. a run made with
`python minizero/train.py --run-dir data/results/ObjectReaching/objectzero/seed0`.

The CLI also draws the uniform random policy's level in each panel (RANDOM_POLICY, dashed; `figure2(..., reference=)`),
the reference every curve has to pass.

Run:
    python minizero/plot.py --results data/results --out data/fig2.png [--table]
    python minizero/plot.py --results data/results runs/grid ...  # several folders: their runs merge
    python minizero/plot.py --results data/results --table        # prints the table, draws no figure
In code: `figure2(load_results("data/results"), "data/fig2.png")`; attention maps of a slots checkpoint:
`attention_maps("data/slots/ObjectReaching_slate.pt", frames, "maps.png")` (drawn by pretrain_slots.attention_figure).
"""
from __future__ import annotations

import csv
import fnmatch
import glob
import os
import re
from dataclasses import dataclass

import numpy as np

from minizero.pretrain_slots import attention_figure  # Fig. 3/4 figure: one helper, beside `evaluate`

# Known names first, in the paper's legend order; anything else follows alphabetically.
ENV_ORDER = ["ObjectReaching", "BlockLifting", "Shapes2D"]
METHOD_ORDER = ["objectzero", "objectzero-k10-b64", "ez-v2", "dreamerv3", "roca", "ocrl", "oc-ca", "oc-sa",
                "objectzero-state", "objectzero-oracle-tip", "objectzero-oracle", "ocrl-oracle"]
# The legend's name of each method folder (--labels overrides; a folder not listed is named by itself).
METHOD_LABELS = {"objectzero": "ObjectZero (SLATE slots)", "objectzero-k10-b64": "ObjectZero (K10 SLATE slots, batch 64)",
                 "ez-v2": "EZ-V2 (pixels)", "ocrl": "PPO, OCRL (SLATE slots)",
                 "objectzero-state": "ObjectZero (simulator states)", "objectzero-oracle": "ObjectZero (ground-truth slots)",
                 "objectzero-oracle-tip": "ObjectZero (ground-truth slots and fingertip pixel)",
                 "ocrl-oracle": "PPO, OCRL (ground-truth slots)", "roca": "ROCA (SLATE slots)",
                 "oc-sa": "OC-SA (pixels, online slots)", "oc-ca": "OC-CA (pixels, online slots)"}
METRICS = {"success_rate": "success rate", "mean_return": "return"}
# The uniform random policy, measured by `python benchmarks/bench_envs.py` (benchmarks/RESULTS.md): ObjectReaching
# over 1000 episodes (its return is its success: reward 1 for the target, 0 otherwise), the others on the 30 evaluation
# episodes that train.py and baselines.py use.
RANDOM_POLICY = {"ObjectReaching": {"success_rate": 0.258, "mean_return": 0.258},
                 "BlockLifting": {"success_rate": 0.0, "mean_return": 2.58},
                 "Shapes2D": {"success_rate": 0.067, "mean_return": -1.11}}


def read_run(path: str) -> dict[str, np.ndarray]:
    """One progress.csv -> {column: float array}; empty cells become NaN, rows are sorted by env_steps."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    if not rows or "env_steps" not in rows[0]:
        raise ValueError(f"{path!r} has no env_steps column or no rows; expected train.py's progress.csv format "
                         f"(env_steps,success_rate,mean_return,...)")
    cols = {k: np.array([float(r[k]) if r.get(k) not in ("", None) else np.nan for r in rows]) for k in rows[0]}
    order = np.argsort(cols["env_steps"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


def _ordered(names, known):
    return sorted(names, key=lambda n: (known.index(n) if n in known else len(known), n))


def load_results(*roots: str) -> dict[str, dict[str, list[dict]]]:
    """{env: {method: [run, ...]}} of every seed CSV under each root (default data/results; the layout is in the
    module docstring). Several roots merge, e.g. runs/grid (baselines.py --grid) adds PPO's grid points as methods."""
    found: dict[str, dict[str, list]] = {}
    for root in roots or ("data/results",):
        paths = glob.glob(os.path.join(root, "*", "*", "seed*.csv")) + \
            glob.glob(os.path.join(root, "*", "*", "seed*", "progress.csv"))
        for path in sorted(paths):
            rel = os.path.relpath(path, root).split(os.sep)
            env, method, seed = rel[0], rel[1], int(re.sub(r"\D", "", rel[2]) or 0)
            found.setdefault(env, {}).setdefault(method, []).append(dict(read_run(path), seed=seed, path=path))
    return {e: {m: found[e][m] for m in _ordered(found[e], METHOD_ORDER)} for e in _ordered(found, ENV_ORDER)}


def mean_std(runs: list[dict], key: str, num: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeds interpolated onto a common env-step grid -> (grid [n], mean [n], std [n]) (population std)."""
    curves = []
    for r in runs:
        ok = ~np.isnan(r[key]) & ~np.isnan(r["env_steps"])
        if ok.any():
            curves.append((r["env_steps"][ok], r[key][ok]))
    if not curves:
        raise ValueError(f"no run has values in column {key!r}")
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)  # where every seed has data
    grid = np.linspace(lo, hi, num) if hi > lo else np.array([hi])
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])  # [S, n]
    return grid, ys.mean(0), ys.std(0)


def figure2(results: dict, path: str | None = None, metrics=tuple(METRICS), num: int = 100,
            reference: dict | None = None, labels: dict | None = None):
    """Paper Fig. 2: a row per metric, a column per task, a line (mean) and band (+-std) per method; reference
    ({env: {metric: level}}, e.g. RANDOM_POLICY) adds a dashed grey line per panel. labels ({method folder: name})
    renames methods in the legend (default METHOD_LABELS); the colour follows the name, so two folders with one name
    share a colour."""
    import matplotlib.pyplot as plt

    if not results:
        raise ValueError("no runs to plot: expected data/results/<env>/<method>/seed<k>.csv files "
                         "(train.py / baselines.py progress.csv); run some first or pass --results DIR")
    envs = list(results)
    labels = METHOD_LABELS if labels is None else labels
    name = {m: labels.get(m, m) for e in envs for m in results[e]}
    methods = _ordered(set(name.values()), [labels.get(m, m) for m in METHOD_ORDER])
    n = len(methods)  # one colour per method in every panel, distinct however many methods there are
    colors = {m: plt.cm.tab10(i) if n <= 10 else plt.cm.tab20(i) if n <= 20 else plt.cm.turbo(i / (n - 1))
              for i, m in enumerate(methods)}
    fig, axes = plt.subplots(len(metrics), len(envs), figsize=(4.2 * len(envs), 3.0 * len(metrics)), squeeze=False)
    for j, env in enumerate(envs):
        for i, key in enumerate(metrics):
            ax = axes[i, j]
            for m, runs in results[env].items():
                grid, mean, std = mean_std(runs, key, num)
                c = colors[name[m]]
                seeds = f"{len(runs)} seeds" if len(runs) > 1 else "1 seed"
                ax.plot(grid, mean, color=c, label=f"{name[m]} ({seeds})")
                ax.fill_between(grid, mean - std, mean + std, color=c, alpha=0.2, linewidth=0)
            if key in (reference or {}).get(env, {}):
                ax.axhline(reference[env][key], color="black", linestyle="--", linewidth=1, label="random policy")  # tab10 has a grey
            ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")  # 20k, not 20000: the ticks stay apart
            ax.set_xlabel("env steps")
            ax.set_ylabel(METRICS.get(key, key))
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(env)
            if key == "success_rate":
                ax.set_ylim(-0.05, 1.05)
    fig.tight_layout()  # before the legends, so that a long one below a column does not shrink the panels
    for j, env in enumerate(envs):
        if len(results[env]) <= 6:  # a few lines: inside, where the success panels are mostly empty
            axes[0, j].legend(fontsize=7, loc="upper right")
        else:  # many (notebook 03 plots every run): below the column, covering no curve
            axes[-1, j].legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.2))
    if path is not None:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")  # "tight" keeps a legend below the panels in the PNG
    return fig


def results_table(results: dict) -> str:
    """The README's results table (markdown): per task and method, each seed's last evaluation, as mean +- std
    (population) over seeds: success rate, return, env steps and wall time."""
    def fmt(x: np.ndarray, digits: int) -> str:
        return "-" if np.isnan(x).all() else f"{np.nanmean(x):.{digits}f} +- {np.nanstd(x):.{digits}f}"

    lines = ["| task | method | seeds | env steps | success rate | return | wall time (min) |", "|---|---|---|---|---|---|---|"]
    for env, methods in results.items():
        for method, runs in methods.items():
            last = {k: np.array([r[k][-1] for r in runs]) for k in ("env_steps", "success_rate", "mean_return",
                                                                     "wall_time")}
            steps = f"{int(last['env_steps'].min())}" + ("" if np.ptp(last["env_steps"]) == 0 else
                                                          f"-{int(last['env_steps'].max())}")
            lines.append(f"| {env} | {method} | {len(runs)} | {steps} | {fmt(last['success_rate'], 2)} | "
                         f"{fmt(last['mean_return'], 2)} | {fmt(last['wall_time'] / 60, 0)} |")
    return "\n".join(lines)


def attention_maps(checkpoint: str, frames: np.ndarray, path: str, title: str = "") -> None:
    """Fig. 3/4: each frame uint8 [N, H, W, 3] and what every slot of a pretrained extractor attends to."""
    from minizero.slots import SlotsExtractor

    extractor = SlotsExtractor.from_checkpoint(checkpoint, device="cpu")
    _, masks = extractor.step(frames, return_masks=True)  # fresh slots per frame: [N, K, H, W]
    attention_figure(path, frames, masks.cpu(), title or os.path.basename(checkpoint))


@dataclass
class PlotArgs:
    """Draw the paper's Fig. 2 from every run CSV under --results."""
    results: tuple[str, ...] = ("data/results",)
    """folders laid out as <env>/<method>/seed<k>.csv (or seed<k>/progress.csv); several merge"""
    out: str | None = None
    """PNG to write; default data/fig2.png, except that --table alone draws no figure"""
    table: bool = False
    """print the README's results table (each seed's last evaluation, mean +- std over seeds)"""
    methods: tuple[str, ...] = ()
    """keep only the method folders matching one of these shell patterns (e.g. '*_v8*' 'ocrl*'); () = all"""
    labels: tuple[str, ...] = ()
    """METHOD=NAME pairs: the legend calls that method folder NAME (e.g. 'ocrl=PPO (OCRL)'); folders given one NAME
    share its colour; () = METHOD_LABELS"""
    random: bool = True
    """draw the random policy's level (RANDOM_POLICY) in each panel; --no-random leaves it out"""


def main(argv: list[str] | None = None) -> str:
    import matplotlib
    import tyro

    matplotlib.use("Agg")  # a file, no window
    args = tyro.cli(PlotArgs, args=argv)
    bad = [x for x in args.labels if "=" not in x]
    if bad:
        raise SystemExit(f"error: --labels {bad} has no '='; give METHOD=NAME pairs, e.g. 'ocrl=PPO (OCRL)'")
    labels = dict(x.split("=", 1) for x in args.labels) if args.labels else None
    results = load_results(*args.results)
    if args.methods:  # keep the matching methods, and the tasks that still have one
        results = {env: {m: runs for m, runs in methods.items() if any(fnmatch.fnmatch(m, p) for p in args.methods)}
                   for env, methods in results.items()}
        results = {env: methods for env, methods in results.items() if methods}
    if not results:
        raise SystemExit(f"error: no seed*.csv or seed*/progress.csv under {list(args.results)} (layout "
                         f"<env>/<method>/seed<k>.csv) match --methods {list(args.methods) or '(all)'}; run "
                         f"train.py / baselines.py with --run-dir there first")
    for env, methods in results.items():
        print(env + ": " + ", ".join(f"{m} x{len(r)}" for m, r in methods.items()))
    out = args.out or (None if args.table else "data/fig2.png")  # --table alone leaves the committed figure be
    if out:
        figure2(results, out, reference=RANDOM_POLICY if args.random else None, labels=labels)
        print(f"wrote {out}")
    if args.table:
        print(results_table(results))
    return out


if __name__ == "__main__":
    main()
