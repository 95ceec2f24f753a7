"""Dynamics evaluation report (paper, "Performance of the Dynamics Model"): markdown + PNG.

    evaluate_dynamics --data datasets/sim --out reports/dynamics runs/*/

Each positional argument is a train_dynamics run directory (its best.pt is used) or a
checkpoint file. The report holds
1. the analogue of the paper's Table I: average first-step tip position (mm) and rotation
   (deg) errors on the model's own training split and on test / traj / date, for the
   MultiResGRU models trained on train / small / 2days / clean (whichever runs are given);
2. error vs auto-regressive step on the test split for every variant trained on "train"
   (windows: N_i true warm-up steps from h = 0, then free auto-regression with the logged
   commands), as step_errors.png;
3. the long-trajectory test on the longest test episode: one-step prediction, then free
   auto-regression with only the commands, then one-step prediction again (paper: 0-150 s,
   150-300 s, after 300 s), as long_test.png. A shorter episode scales the three phases
   proportionally, keeping a free run of at least 100 s where it can, and the report says so.
First-step errors come from continuous one-step prediction over each episode (true o_t in,
hidden state carried along, the first N_i steps of an episode only warm up), evaluated in
chunks with an N_i-step warm-up each. "no motion" (o_{t+1} = o_t) is listed as a yardstick.
"""

import argparse
import datetime
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch

from tdcr_core.observation import DT, TIP_POSITION
from tdcr_training import checkpoints, dataset
from tdcr_training.episode import Episode
from tdcr_training.models import DynamicsModel, model_from_checkpoint, pose_errors
from tdcr_training.windows import WindowSampler

TABLE_SPLITS = ("train", "small", "2days", "clean")
EVAL_SPLITS = ("test", "traj", "date")
FULL_PHASES_S = (150.0, 300.0, 350.0)  # one-step until 150 s, free until 300 s, one-step until 350 s


# ----------------------------------------------------------------------------- models
def load_runs(paths: list, device: str = "cpu") -> list[dict]:
    """[{name, variant, train_split, model, checkpoint}] from run directories or checkpoint files."""
    runs = []
    for path in map(Path, paths):
        file = path if path.is_file() else next((path / n for n in ("best.pt", "last.pt") if (path / n).exists()), None)
        if file is None:
            raise FileNotFoundError(f"{path}: neither a checkpoint nor a run directory with best.pt")
        checkpoint = checkpoints.load_checkpoint(file, checkpoints.DYNAMICS_CHECKPOINT, device)
        model = model_from_checkpoint(checkpoint, device)
        config = checkpoint["config"]
        runs.append({
            "name": f"{model.variant} ({config['data']['train_split']})",
            "variant": model.variant,
            "train_split": config["data"]["train_split"],
            "seed": config["train"]["seed"],
            "epochs": config["train"]["epochs"],
            "hidden": config["model"]["hidden"],
            "epoch": checkpoint["epoch"],
            "minutes": sum(record["seconds"] for record in checkpoint["history"]) / 60,
            "n_rollout": config["train"]["n_rollout"],
            "parameters": model.describe()["parameters"],
            "checkpoint": os.path.relpath(file),  # a report names files as the repository sees them
            "model": model,
        })
    return runs


def group_runs(runs: list[dict]) -> dict[str, list[dict]]:
    """Runs by name (variant and training split), in order: the seeds of one configuration.
    Seeds of a group must differ and share a training budget, or their spread would mean nothing."""
    groups = {}
    for run in runs:
        groups.setdefault(run["name"], []).append(run)
    for name, members in groups.items():
        seeds, files = [r["seed"] for r in members], ", ".join(r["checkpoint"] for r in members)
        if len(set(seeds)) < len(seeds):
            raise ValueError(f"{name}: two runs with the same seed ({files})")
        if len({r["epochs"] for r in members}) > 1:
            raise ValueError(f"{name}: runs trained for different epochs ({files})")
    return groups


def _spread(values) -> tuple[np.ndarray, np.ndarray]:
    """Mean and sample standard deviation (0 for one value) along the first axis."""
    values = np.asarray(values, dtype=float)
    return values.mean(0), (values.std(0, ddof=1) if len(values) > 1 else np.zeros(values.shape[1:]))


# ----------------------------------------------------------------------------- metrics
def first_step_errors(model: DynamicsModel, episodes: list[Episode], chunk: int = 500,
                      batch: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and rotation [rad] errors of one-step predictions, in episode and row order."""
    n_i = model.n_warmup
    segments = []
    for episode in episodes:
        for start in range(0, len(episode) - n_i - 1, chunk):
            segments.append((episode, start, min(start + n_i + chunk + 1, len(episode))))
    errors = [None] * len(segments)
    by_length = {}
    for index, (_, start, stop) in enumerate(segments):
        by_length.setdefault(stop - start, []).append(index)
    with torch.no_grad():
        for indices in by_length.values():
            for i in range(0, len(indices), batch):
                group = indices[i : i + batch]
                obs = torch.tensor(np.stack([segments[k][0].obs[segments[k][1] : segments[k][2]] for k in group]),
                                   dtype=torch.float32)
                cmd = torch.tensor(np.stack([segments[k][0].cmd[segments[k][1] : segments[k][2]] for k in group]),
                                   dtype=torch.float32)
                prediction = model.rollout(obs, cmd, "teacher")
                for k, pred, target in zip(group, prediction, obs[:, n_i + 1 :]):
                    errors[k] = pose_errors(pred, target)
    if not errors:
        return np.array([]), np.array([])
    return tuple(np.concatenate(part) for part in zip(*errors))


def no_motion_errors(episodes: list[Episode], n_warmup: int) -> tuple[np.ndarray, np.ndarray]:
    """Errors of predicting o_{t+1} = o_t on the same steps first_step_errors scores."""
    parts = [pose_errors(e.obs[n_warmup:-1], e.obs[n_warmup + 1 :]) for e in episodes if len(e) > n_warmup + 1]
    return tuple(np.concatenate(errors) for errors in zip(*parts))


def rollout_errors(model: DynamicsModel, episodes: list[Episode], horizon: int, stride: int, max_windows: int,
                   batch: int = 64) -> tuple[np.ndarray, np.ndarray, int]:
    """Mean position [m] and rotation [rad] error at each auto-regressive step (horizon,)."""
    sampler = WindowSampler(episodes, model.n_warmup + horizon + 1, stride)
    starts = sampler.evenly_spaced(max_windows)
    position = np.zeros(horizon)
    rotation = np.zeros(horizon)
    with torch.no_grad():
        for i in range(0, len(starts), batch):
            obs, cmd = sampler.batch(starts[i : i + batch])
            prediction = model.rollout(obs, cmd, "grad")
            position_error, rotation_error = pose_errors(prediction, obs[:, model.n_warmup + 1 :])
            position += position_error.reshape(len(obs), horizon).sum(0)
            rotation += rotation_error.reshape(len(obs), horizon).sum(0)
    return position / len(starts), rotation / len(starts), len(starts)


MIN_FREE_S = 100.0  # [s] shortest free run of a shortened long test, where the episode allows it
MIN_ONE_STEP_S = 10.0  # [s] of one-step prediction it keeps before and after the free run


def long_phases(duration_s: float, full: tuple = FULL_PHASES_S, min_free: float = MIN_FREE_S) -> tuple[tuple, float]:
    """Phase boundaries [s] (free from, free until, end) and the scale applied to fit the episode.

    A shorter episode scales the three phases; if that leaves the free run below min_free and the
    episode is long enough, the free run keeps min_free and the one-step phases share the rest in
    the full test's proportion (the scale then refers to them)."""
    scale = min(1.0, duration_s / full[2])
    t1, t2, end = (scale * t for t in full)
    if t2 - t1 < min_free and duration_s >= min_free + 2 * MIN_ONE_STEP_S:
        rest = duration_s - min_free
        scale = rest / (full[0] + full[2] - full[1])
        t1, t2, end = scale * full[0], scale * full[0] + min_free, duration_s
    return (t1, t2, end), scale


def long_test(model: DynamicsModel, episode: Episode, free_from: int, free_until: int) -> np.ndarray:
    """Predictions along one episode; true o_t is fed except on steps [free_from, free_until)."""
    obs = torch.tensor(episode.obs, dtype=torch.float32)
    cmd = torch.tensor(episode.cmd, dtype=torch.float32)
    predicted = obs.clone()
    with torch.no_grad():
        h = model.initial_state(1)
        o = obs[:1]
        for t in range(len(obs) - 1):
            o_next, h = model.step(o, cmd[t : t + 1], h)
            predicted[t + 1] = o_next[0]
            o = o_next if free_from <= t + 1 < free_until else obs[t + 1 : t + 2]
    return predicted.double().numpy()


# ----------------------------------------------------------------------------- report
def evaluate(runs: list[dict], splits: dict, out_dir: str | Path, horizon: int | None = None, stride: int | None = None,
             max_windows: int = 2000, long_split: str = "test", table_variant: str = "MultiResGRU",
             curve_split: str = "train", log=print, source: str = "") -> dict:
    """Every part of the report (module docstring) for `runs` (load_runs) on `splits`; writes report.md,
    results.json and the PNGs into out_dir and returns the results."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not runs:
        raise ValueError("no models to evaluate")
    results = {"created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
               "source": source, "splits": {k: _split_info(v) for k, v in splits.items()},
               "models": [{k: v for k, v in r.items() if k != "model"} for r in runs]}

    # Table I
    groups = group_runs(runs)
    split_order = {split: k for k, split in enumerate(TABLE_SPLITS)}
    table_groups = sorted(((name, members) for name, members in groups.items()
                           if members[0]["variant"] == table_variant),
                          key=lambda item: split_order.get(item[1][0]["train_split"], len(split_order)))
    columns = ["own"] + [s for s in EVAL_SPLITS if splits.get(s)]
    table = []
    for name, members in table_groups:
        row = {"train_split": members[0]["train_split"], "seeds": len(members)}
        for column in columns:
            split = row["train_split"] if column == "own" else column
            if not splits.get(split):
                row[column] = None
                continue
            per_seed = []
            for run in members:
                position, rotation = first_step_errors(run["model"], splits[split])
                per_seed.append((1e3 * float(position.mean()), float(np.degrees(rotation.mean()))))
            (mm, deg), (mm_std, deg_std) = _spread(per_seed)
            row[column] = {"mm": float(mm), "deg": float(deg), "mm_std": float(mm_std), "deg_std": float(deg_std),
                           "steps": int(position.size)}
            log(f"table: {name} on {split}: {mm:.3f} mm {deg:.3f} deg ({len(members)} seeds)")
        table.append(row)
    n_warmup = runs[0]["model"].n_warmup
    still = {}
    for column in columns[1:]:
        position, rotation = no_motion_errors(splits[column], n_warmup)
        still[column] = {"mm": 1e3 * float(position.mean()), "deg": float(np.degrees(rotation.mean()))}
    results["table"] = {"variant": table_variant, "columns": columns, "rows": table, "no_motion": still}

    # error vs auto-regressive step
    curve_groups = {name: members for name, members in groups.items() if members[0]["train_split"] == curve_split}
    horizon = horizon or max(r["n_rollout"] for r in runs)
    curves = {}
    if splits.get("test") and curve_groups:
        stride = stride or horizon
        for name, members in curve_groups.items():
            per_seed = []
            for run in members:
                position, rotation, count = rollout_errors(run["model"], splits["test"], horizon, stride, max_windows)
                per_seed.append((1e3 * position, np.degrees(rotation)))
            (mm, deg), (mm_std, deg_std) = _spread(per_seed)
            curves[name] = {"mm": mm.tolist(), "deg": deg.tolist(), "mm_std": mm_std.tolist(),
                            "deg_std": deg_std.tolist(), "windows": count, "seeds": len(members)}
            log(f"steps: {name}: step 1 {mm[0]:.3f} mm, step {horizon} {mm[-1]:.2f} mm "
                f"({count} windows, {len(members)} seeds)")
        _plot_steps(curves, out_dir / "step_errors.png")
    results["steps"] = {"split": "test", "horizon": horizon, "stride": stride, "curves": curves}

    # long trajectory
    long = {}
    if splits.get(long_split) and curve_groups:
        episode = max(splits[long_split], key=len)
        (t1, t2, end), scale = long_phases(episode.duration)
        steps = [int(round(t / DT)) for t in (t1, t2, end)]
        traces = {}
        for name, members in curve_groups.items():
            per_seed = []
            for run in members:
                predicted = long_test(run["model"], episode, steps[0], steps[1])
                position, rotation = pose_errors(predicted, episode.obs)
                phases = [(run["model"].n_warmup, steps[0]), (steps[0], steps[1]), (steps[1], steps[2])]
                per_seed.append([(1e3 * float(position[a:b].mean()), float(np.degrees(rotation[a:b].mean())))
                                 if b > a else (np.nan, np.nan) for a, b in phases])
                if name not in traces:  # the plot shows the first seed of each configuration
                    traces[name] = (predicted[: steps[2]], position[: steps[2]])
            mean, std = _spread(per_seed)
            long[name] = {key: [None if np.isnan(v) else float(v) for v in values[:, k]]
                          for key, values, k in (("mm", mean, 0), ("deg", mean, 1), ("mm_std", std, 0),
                                                 ("deg_std", std, 1))}
            log(f"long: {name}: " + ", ".join(f"{v:.2f} mm" for v in long[name]["mm"] if v is not None))
        _plot_long(episode.obs[: steps[2]], traces, (t1, t2), out_dir / "long_test.png")
        results["long"] = {"split": long_split, "episode": episode.tags.get("name", "longest"),
                           "duration_s": episode.duration, "phases_s": [t1, t2, end], "scale": scale,
                           "models": long}
    results["claims"] = paper_claims(results)
    (out_dir / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    (out_dir / "report.md").write_text(_markdown(results))
    return results


# The paper's statements about its ablation and Table I, each as "A has a lower error than B":
# (statement, A, B, metric); a metric is ("step", k) for auto-regressive step k (-1: the last),
# ("free", None) for the long free run, ("table", column) for a Table I column.
PAPER_CLAIMS = (
    ("residual prediction: without it the first step is far worse", "MultiResGRU (train)", "MultiGRU (train)",
     ("step", 1)),
    ("residual prediction: without it the first step is far worse", "MultiResGRU (train)", "GRU (train)", ("step", 1)),
    ("teacher forcing (ResGRU_TF) accumulates error fastest", "ResGRU (train)", "ResGRU_TF (train)", ("step", -1)),
    ("gradients through the fed-back prediction improve multi-step precision", "MultiResGRU (train)", "ResGRU (train)",
     ("step", -1)),
    ("the GRU cell is the best backbone", "MultiResGRU (train)", "MultiResLSTM (train)", ("step", -1)),
    ("the GRU cell is the best backbone", "MultiResGRU (train)", "MultiResRNN (train)", ("step", -1)),
    ("the hidden state matters in the long free run", "MultiResGRU (train)", "ResMLP (train)", ("free", None)),
    ("observation paths matter in the long free run", "MultiResGRU (train)", "ResGRU (train)", ("free", None)),
    ("teacher forcing diverges in the long free run", "MultiResGRU (train)", "ResGRU_TF (train)", ("free", None)),
    *((f"D_train generalises better than D_{subset}", "MultiResGRU (train)", f"MultiResGRU ({subset})",
       ("table", column)) for subset in ("small", "2days", "clean") for column in EVAL_SPLITS),
)


def paper_claims(results: dict) -> list[dict]:
    """Each PAPER_CLAIMS statement the runs can test: both means with their seed spread [mm] and
    the verdict: "holds" (A lower by more than the combined spread), "reversed" or "not separated"."""
    def value(name, metric):
        kind, where = metric
        if kind == "step" and name in results["steps"]["curves"]:
            curve, k = results["steps"]["curves"][name], (where - 1 if where > 0 else where)
            return curve["mm"][k], curve["mm_std"][k]
        if kind == "free" and name in results.get("long", {}).get("models", {}):
            model = results["long"]["models"][name]
            return (model["mm"][1], model["mm_std"][1]) if model["mm"][1] is not None else None
        if kind == "table":
            row = next((r for r in results["table"]["rows"] if f"{results['table']['variant']} ({r['train_split']})"
                        == name), None)
            return (row[where]["mm"], row[where]["mm_std"]) if row and row.get(where) else None
        return None

    claims = []
    for statement, lower, higher, metric in PAPER_CLAIMS:
        values = [value(name, metric) for name in (lower, higher)]
        if None in values:
            continue
        (a, a_std), (b, b_std) = values
        margin = math.hypot(a_std, b_std)
        verdict = "holds" if b - a > margin else "reversed" if a - b > margin else "not separated"
        where = {"step": lambda k: f"step {k if k > 0 else results['steps']['horizon']}",
                 "free": lambda _: "free run", "table": lambda c: f"first step on D_{c}"}[metric[0]](metric[1])
        claims.append({"statement": statement, "lower": lower, "higher": higher, "metric": where,
                       "values": [a, a_std, b, b_std], "verdict": verdict})
    return claims


def _split_info(episodes):
    steps = sum(len(e) for e in episodes)
    return {"episodes": len(episodes), "steps": steps, "duration_s": round(steps * DT, 1)}


def _pair(mm, deg, mm_std=0.0, deg_std=0.0, seeds=1, unit=""):
    """'mm / deg°', each with '± std' when several seeds make a spread."""
    spread = (f" ± {mm_std:.2f}", f" ± {deg_std:.2f}") if seeds > 1 else ("", "")
    return f"{mm:.2f}{spread[0]}{unit} / {deg:.2f}{spread[1]}°"


def _cell(value, seeds=1):
    if value is None:
        return "-"
    return _pair(value["mm"], value["deg"], value.get("mm_std", 0.0), value.get("deg_std", 0.0), seeds)


def _markdown(results):
    source = f" from `{results['source']}`" if results["source"] else ""
    lines = ["# Dynamics model evaluation", "", f"Generated {results['created_utc']}{source}.",
             "", "| split | episodes | steps | duration |", "|---|---|---|---|"]
    for name, info in results["splits"].items():
        lines.append(f"| {name} | {info['episodes']} | {info['steps']} | {info['duration_s'] / 60:.1f} min |")
    table = results["table"]
    names = {"own": "training set", "test": "D_test", "traj": "D_traj", "date": "D_date"}
    lines += ["", f"## Average first-step prediction errors ({table['variant']}, mm / deg)", "",
              "| trained on | seeds | " + " | ".join(names[c] for c in table["columns"]) + " |",
              "|---|---" + "|---" * len(table["columns"]) + "|"]
    for row in table["rows"]:
        lines.append(f"| D_{row['train_split']} | {row['seeds']} | "
                     + " | ".join(_cell(row[c], row["seeds"]) for c in table["columns"]) + " |")
    lines.append("| no motion (o_{t+1} = o_t) | - | - | "
                 + " | ".join(_cell(table["no_motion"].get(c)) for c in table["columns"][1:]) + " |")
    lines += ["", "Continuous one-step prediction over every episode of the split (true o_t in, hidden state "
              "carried, the first N_i steps of each episode only warm up); with several seeds, mean ± standard "
              "deviation over them.", ""]
    steps = results["steps"]
    if steps["curves"]:
        h = steps["horizon"]
        marks = sorted({1, min(10, h), max(1, h // 2), h})
        lines += [f"## Error vs auto-regressive step (D_test, horizon {h})", "", "![](step_errors.png)", "",
                  "| model | seeds | windows | " + " | ".join(f"step {k}" for k in marks) + " |",
                  "|---|---|---" + "|---" * len(marks) + "|"]
        for name, curve in steps["curves"].items():
            lines.append(f"| {name} | {curve['seeds']} | {curve['windows']} | " + " | ".join(
                _pair(curve["mm"][k - 1], curve["deg"][k - 1], curve["mm_std"][k - 1], curve["deg_std"][k - 1],
                      curve["seeds"]) for k in marks) + " |")
        lines += ["", f"Windows every {steps['stride']} steps: N_i true warm-up steps from h = 0, then free "
                  "auto-regression with the logged commands; step 1 is the first-step prediction.", ""]
    if "long" in results:
        long = results["long"]
        t1, t2, end = long["phases_s"]
        lines += ["## Long trajectory", "", "![](long_test.png)", "",
                  f"Episode `{long['episode']}` of {long['split']} ({long['duration_s']:.1f} s): one-step "
                  f"prediction 0-{t1:.1f} s, free auto-regression {t1:.1f}-{t2:.1f} s (commands only), "
                  f"one-step again {t2:.1f}-{end:.1f} s."]
        if long["scale"] < 1.0:
            lines.append("The episode is shorter than the full-scale test (150 s / 150 s / 50 s), so the phases "
                         f"are scaled by {long['scale']:.3f} (the free run keeps at least {MIN_FREE_S:.0f} s where "
                         "the episode allows).")
        lines += ["", "| model | one-step | auto-regressive | one-step after |", "|---|---|---|---|"]
        seeds = {name: curve["seeds"] for name, curve in steps["curves"].items()}
        for name, v in long["models"].items():
            lines.append(f"| {name} | " + " | ".join(
                "-" if mm is None else _pair(mm, deg, mm_std, deg_std, seeds.get(name, 1), unit=" mm")
                for mm, deg, mm_std, deg_std in zip(v["mm"], v["deg"], v["mm_std"], v["deg_std"])) + " |")
        lines.append("")
    if results["claims"]:
        lines += ["## The paper's claims on this data", "",
                  "Each claim as \"A has a lower tip position error than B\"; it holds where A's mean is lower by more "
                  "than the two spreads combined (the root of the sum of their squared standard deviations over "
                  "seeds), is reversed where B's is, and is not separated otherwise.", "",
                  "| claim | A | B | where | A (mm) | B (mm) | verdict |", "|---|---|---|---|---|---|---|"]
        for c in results["claims"]:
            a, a_std, b, b_std = c["values"]
            lines.append(f"| {c['statement']} | {c['lower']} | {c['higher']} | {c['metric']} | {a:.2f} ± {a_std:.2f} "
                         f"| {b:.2f} ± {b_std:.2f} | {c['verdict']} |")
        lines.append("")
    lines += ["## Models", "", "| model | seed | width | parameters | epochs | epoch of the checkpoint | "
              "training wall time | checkpoint |", "|---|---|---|---|---|---|---|---|"]
    for m in results["models"]:
        lines.append(f"| {m['name']} | {m['seed']} | {m['hidden']} | {m['parameters']:,} | {m['epochs']} | "
                     f"{m['epoch']} | {m['minutes']:.1f} min | `{m['checkpoint']}` |")
    return "\n".join(lines) + "\n"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_steps(curves, path):
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, curve in curves.items():
        steps = np.arange(1, len(curve["mm"]) + 1)
        for ax, key in zip(axes, ("mm", "deg")):
            mean, std = np.array(curve[key]), np.array(curve[f"{key}_std"])
            line, = ax.plot(steps, mean, label=name, lw=2.2 if name.startswith("MultiResGRU") else 1.2)
            if curve["seeds"] > 1:  # the spread over seeds
                ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    for ax, unit in zip(axes, ("position error [mm]", "rotation error [deg]")):
        ax.set_xlabel("auto-regressive step")
        ax.set_ylabel(unit)
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Prediction error vs auto-regressive step (D_test)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_long(truth, traces, phases, path):
    plt = _pyplot()
    time = np.arange(len(truth)) * DT
    fig, axes = plt.subplots(3, 1, figsize=(12, 8), sharex=True)
    for k, ax in enumerate(axes[:2]):
        ax.plot(time, 1e3 * truth[:, TIP_POSITION][:, k], color="k", lw=1.5, label="measured")
        for name, (predicted, _) in traces.items():
            ax.plot(time, 1e3 * predicted[:, TIP_POSITION][:, k], lw=0.9, label=name)
        ax.set_ylabel(f"tip {'xy'[k]} [mm]")
    for name, (_, error) in traces.items():
        axes[2].plot(time[1:], 1e3 * error[1:], lw=0.9, label=name)  # row 0 is given, not predicted
    axes[2].set_yscale("log")
    axes[2].set_ylabel("position error [mm]")
    axes[2].set_xlabel("time [s]")
    for ax in axes:
        ax.axvspan(phases[0], phases[1], color="0.9", zorder=0)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3)
    fig.suptitle("Long trajectory: one-step, free auto-regression (shaded), one-step")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """The evaluate_dynamics command; returns the exit status."""
    parser = argparse.ArgumentParser(description="Evaluate trained dynamics models; writes report.md and PNGs.")
    parser.add_argument("runs", nargs="+", type=Path, help="train_dynamics run directories or checkpoints")
    parser.add_argument("--data", required=True, help="dataset directory (tdcr_training.dataset)")
    parser.add_argument("--out", required=True, type=Path, help="report directory")
    parser.add_argument("--horizon", type=int, default=None, help="auto-regressive steps (default: the models' N_r)")
    parser.add_argument("--stride", type=int, default=None, help="steps between windows (default: horizon)")
    parser.add_argument("--max-windows", type=int, default=2000)
    parser.add_argument("--long-split", default="test")
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        runs = load_runs(args.runs)
        evaluate(runs, dataset.load_splits(args.data), args.out, args.horizon, args.stride, args.max_windows,
                 args.long_split, source=os.path.relpath(args.data))
    except (FileNotFoundError, ValueError) as error:
        print(f"evaluate_dynamics: {error}", file=sys.stderr)
        return 1
    print(f"report: {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
