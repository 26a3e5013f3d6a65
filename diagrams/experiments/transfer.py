"""The transfer tables: what executing human motion buys, from the job results of `compare` runs.

`transfer_report(run_dir)` reads every finished job of a run folder (`runs/<job>/result.json`, so a run still
going gives the table of what has finished) and gives per task and method, over seeds, the mean with a 95 %
bootstrap interval of: mean success over all episodes, success over episodes 1-50, episodes to converge (the
existing rule; a censored run counts as its budget), real env steps to converge, the same with the prior's
collection added (episodes and steps), and the held-out success of the final policy where `dvrk-sf evaluate`
results were written beside the job (`heldout-<mode>.json`). `gate_checks` and `prior_checks` apply the rules
declared in docs/results.md ("Declared criteria" and "Prior buffer study (stage 1)") to those figures.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from diagrams.tasks.registry import get_task
from sf_policy.metrics import bootstrap_interval

EARLY_EPISODES = 50
HELDOUT_FILE = "heldout-{mode}.json"
# Gate: (arm, its matched non-human arm); the arms whose data were not designed for the task come first.
GATE_PAIRS = (
    ("adl-replay-ours", "adl-replay-nonhuman-ours"),
    ("adl-replay-invariants", "adl-replay-nonhuman-invariants"),
    ("adl-replay", "adl-replay-nonhuman"),
    ("adl-replay-lasa", "adl-replay-nonhuman-lasa"),
)
# Arms whose data encode the task's solution or need no human (shown, never counted) on tasks without an object.
NOT_COUNTED_ON_REACH = ("adl-replay", "adl-replay-lasa")
PRIOR_CANDIDATES = ("sac-her-sb3-adl-prior-ours", "sac-her-sb3-adl-prior-invariants")
PRIOR_CONTROLS = (
    "sac-her-sb3-adl-prior-nonhuman",
    "sac-her-sb3-adl-prior-nonhuman-ours",
    "sac-her-sb3",
    "sac-her-sb3-prior-random",
)
NONE_ARM, ORACLE_ARM = "sac-her-sb3", "sac-her-sb3-prior-oracle"
JUMP_START_CANDIDATES = ("sac-her-sb3-jump-start-ours", "sac-her-sb3-jump-start-invariants")
JUMP_START_CONTROLS = ("sac-her-sb3-jump-start-nonhuman-ours", "sac-her-sb3")
FIGURES = (
    ("success", "mean success, all episodes", True),
    ("early_success", f"success, episodes 1-{EARLY_EPISODES}", True),
    ("episodes", "episodes to converge", False),
    ("episodes_with_prior", "episodes to converge + prior episodes", False),
    ("steps", "env steps to converge", False),
    ("steps_with_prior", "env steps to converge + prior steps", False),
    ("heldout_kinematic", "held-out success, kinematic", True),
    ("heldout_multibody", "held-out success, multibody", True),
    ("solver_failures", "episodes ended by the contact solver", False),
)


def read_results(run_dir) -> list[dict]:
    """The values of the run folder's finished jobs, with their job folder under '_folder'."""
    runs = pathlib.Path(run_dir) / "runs"
    if not runs.is_dir():
        raise ValueError(f"run_dir: {run_dir} holds no runs/ folder (a compare run folder was expected)")
    from diagrams.experiments.sweep import load_result

    values = []
    for path in sorted(runs.glob("*/result.json")):
        record = load_result(path.parent, str(pathlib.Path(run_dir).resolve()))  # bounded, checked, paths moved
        value = None if record is None else record.get("value")
        if isinstance(value, dict) and "scores" in value:
            values.append({**value, "_folder": str(path.parent)})
    return values


def run_figures(value: dict) -> dict:
    """One job's figures (FIGURES keys); held-out ones only where their files exist."""
    from diagrams.learners.runner import episode_success
    from diagrams.tasks import task_spec

    spec = task_spec(value["task"])
    successes = np.asarray([episode_success(spec, score) for score in value["scores"]], dtype=float)
    metrics = value["metrics"]
    prior_episodes, prior_steps = int(value.get("prior_episodes", 0)), int(value.get("prior_steps", 0))
    figures = {
        "success": float(np.mean(successes)),
        "early_success": float(np.mean(successes[:EARLY_EPISODES])),
        "episodes": float(metrics["convergence_episode"]),
        "episodes_with_prior": float(metrics["convergence_episode"] + prior_episodes),
        "steps": float(metrics["data_efficiency"]),
        "steps_with_prior": float(metrics["data_efficiency"] + prior_steps),
        "converged": bool(metrics["converged"]),
    }
    if "solver_failures" in value:
        figures["solver_failures"] = float(value["solver_failures"])
    for mode in ("kinematic", "multibody"):
        path = pathlib.Path(value["_folder"]) / HELDOUT_FILE.format(mode=mode)
        if path.is_file():
            figures[f"heldout_{mode}"] = float(json.loads(path.read_text())["success_rate"])
    return figures


def summarize_runs(values: list[dict]) -> dict:
    """{task: {method: {figure: {mean, interval, values}, seeds, converged}}}."""
    table: dict = {}
    for value in values:
        per_seed = table.setdefault(value["task"], {}).setdefault(value["method"], {})
        per_seed[int(value["seed"])] = run_figures(value)
    summary = {}
    for task, methods in table.items():
        summary[task] = {}
        for method, seeds in methods.items():
            entry = {"seeds": sorted(seeds), "converged": sum(f["converged"] for f in seeds.values())}
            for key, _, _ in FIGURES:
                numbers = [seeds[s][key] for s in sorted(seeds) if key in seeds[s]]
                if numbers:
                    entry[key] = {
                        "mean": float(np.mean(numbers)),
                        "interval": list(bootstrap_interval(numbers)),
                        "values": numbers,
                    }
            summary[task][method] = entry
    return summary


def _above(summary_task: dict, arm: str, other: str, key: str, higher_is_better: bool) -> bool | None:
    """Whether `arm`'s interval lies wholly on the better side of `other`'s (None: either is missing)."""
    a, b = summary_task.get(arm, {}).get(key), summary_task.get(other, {}).get(key)
    if a is None or b is None:
        return None
    if higher_is_better:
        return a["interval"][0] > b["interval"][1]
    return a["interval"][1] < b["interval"][0]


def gate_checks(summary: dict) -> dict:
    """Per task: for each (arm, matched non-human arm) that ran, whether the arm's success interval lies
    above the non-human one's, whether it counts for the gate, and the gate's verdict."""
    verdicts = {}
    for task, entry in summary.items():
        grasp = not any(arm in entry for arm in ("adl-replay-ours", "adl-replay-invariants"))
        pairs = []
        for arm, control in GATE_PAIRS:
            if arm in entry and control in entry:
                counts = grasp if arm == "adl-replay" else arm not in NOT_COUNTED_ON_REACH
                separated = _above(entry, arm, control, "success", True)
                pairs.append({"arm": arm, "control": control, "separates": separated, "counts": counts})
        counted = [p for p in pairs if p["counts"]]
        verdicts[task] = {
            "pairs": pairs,
            "separates": any(p["separates"] for p in counted) if counted else None,
        }
    return verdicts


def prior_checks(summary_task: dict) -> dict:
    """The declared pass rule for each candidate arm, and whether the study is void."""
    void = _above(summary_task, ORACLE_ARM, NONE_ARM, "episodes", False)
    out = {"void": None if void is None else not void, "candidates": {}}
    none = summary_task.get(NONE_ARM, {})
    for arm in PRIOR_CANDIDATES:
        entry = summary_task.get(arm)
        if entry is None:
            continue
        controls = [c for c in PRIOR_CONTROLS if c in summary_task and c != arm]
        checks = {
            "episodes_disjoint_below": {c: _above(summary_task, arm, c, "episodes", False) for c in controls},
            "early_success_disjoint_above": {c: _above(summary_task, arm, c, "early_success", True) for c in controls},
        }
        if "episodes" in none:
            checks["with_prior_at_most_none_over_1.5"] = (
                entry["episodes_with_prior"]["mean"] <= none["episodes"]["mean"] / 1.5
            )
        if "heldout_kinematic" in none and "heldout_kinematic" in entry:
            checks["heldout_not_below_none_by_0.05"] = (
                entry["heldout_kinematic"]["mean"] >= none["heldout_kinematic"]["mean"] - 0.05
            )
        missing = [c for c in PRIOR_CONTROLS if c not in summary_task and c != arm]
        flat = [v for group in checks.values() for v in (group.values() if isinstance(group, dict) else [group])]
        passed = None if missing or None in flat or "heldout_not_below_none_by_0.05" not in checks else all(flat)
        out["candidates"][arm] = {"checks": checks, "missing_controls": missing, "passes": passed}
    return out


def jump_start_checks(summary_task: dict) -> dict:
    """The declared pass rule of the jump-start study for each candidate arm (docs/results.md, stage 2): its
    intervals of episodes to converge below and of early success above every control's, its env steps to
    converge (the guide's included) at most none's over 1.5, its held-out success not below none's by 0.05."""
    out = {}
    none = summary_task.get(NONE_ARM, {})
    for arm in JUMP_START_CANDIDATES:
        entry = summary_task.get(arm)
        if entry is None:
            continue
        controls = [c for c in JUMP_START_CONTROLS if c in summary_task]
        checks = {
            "episodes_disjoint_below": {c: _above(summary_task, arm, c, "episodes", False) for c in controls},
            "early_success_disjoint_above": {c: _above(summary_task, arm, c, "early_success", True) for c in controls},
        }
        if "steps" in none:
            checks["steps_at_most_none_over_1.5"] = entry["steps"]["mean"] <= none["steps"]["mean"] / 1.5
        if "heldout_kinematic" in none and "heldout_kinematic" in entry:
            checks["heldout_not_below_none_by_0.05"] = (
                entry["heldout_kinematic"]["mean"] >= none["heldout_kinematic"]["mean"] - 0.05
            )
        missing = [c for c in JUMP_START_CONTROLS if c not in summary_task]
        flat = [v for group in checks.values() for v in (group.values() if isinstance(group, dict) else [group])]
        passed = None if missing or None in flat or "heldout_not_below_none_by_0.05" not in checks else all(flat)
        out[arm] = {"checks": checks, "missing_controls": missing, "passes": passed}
    return out


def _cell(entry: dict, key: str) -> str:
    figure = entry.get(key)
    if figure is None:
        return "–"
    low, high = figure["interval"]
    if max(abs(figure["mean"]), abs(high)) >= 100:
        return f"{figure['mean']:,.0f} [{low:,.0f}, {high:,.0f}]"
    return f"{figure['mean']:.2f} [{low:.2f}, {high:.2f}]"


def transfer_report(run_dir) -> tuple[dict, str]:
    """(summary with checks, markdown) of a run folder."""
    summary = summarize_runs(read_results(run_dir))
    lines = [f"# Transfer: {pathlib.Path(run_dir).name}", ""]
    for task, entry in summary.items():
        keys = [k for k, _, _ in FIGURES if any(k in e for e in entry.values())]
        lines += [
            f"## {task}",
            "",
            "| method | seeds | converged | " + " | ".join(label for k, label, _ in FIGURES if k in keys) + " |",
        ]
        lines.append("|" + "---|" * (3 + len(keys)))
        for method, figures in entry.items():
            cells = [_cell(figures, k) for k in keys]
            lines.append(f"| {method} | {len(figures['seeds'])} | {figures['converged']} | " + " | ".join(cells) + " |")
        lines.append("")
    gate = gate_checks(summary)
    checks = {
        "gate": gate,
        "prior": {task: prior_checks(entry) for task, entry in summary.items()},
        "jump_start": {task: jump_start_checks(entry) for task, entry in summary.items()},
    }
    lines += ["Mean over seeds [95 % bootstrap interval]; a single seed has a zero-width interval.", ""]
    for task, verdict in gate.items():
        if verdict["pairs"]:
            described = ", ".join(
                f"{p['arm']} vs {p['control']}: {'separates' if p['separates'] else 'does not separate'}"
                f"{'' if p['counts'] else ' (not counted)'}"
                for p in verdict["pairs"]
            )
            lines.append(f"- gate on {task}: {described}; verdict: {verdict['separates']}")
    for task, verdict in checks["prior"].items():
        for arm, result in verdict["candidates"].items():
            lines.append(
                f"- prior on {task}: {arm} passes: {result['passes']} (void: {verdict['void']}; missing controls: "
                f"{', '.join(result['missing_controls']) or 'none'})"
            )
    for task, candidates in checks["jump_start"].items():
        for arm, result in candidates.items():
            lines.append(
                f"- jump start on {task}: {arm} passes: {result['passes']} (missing controls: "
                f"{', '.join(result['missing_controls']) or 'none'})"
            )
    return {"summary": summary, "checks": checks}, "\n".join(lines) + "\n"


def evaluate_finished_learners(run_dir, episodes: int = 50, modes=("kinematic", "multibody"), log=None) -> list:
    """Held-out success of every finished SB3 learner job of the run folder that has none yet: its saved policy
    (`sb3-policy.zip`) on `episodes` evaluation episodes per mode (`diagrams.learners.sb3_runner.evaluate_sb3_policy`,
    the episodes `dvrk-sf evaluate` runs), written atomically beside the job as heldout-<mode>.json."""
    from diagrams.files import write_json_atomic
    from diagrams.learners.sb3_runner import POLICY_FILE, evaluate_sb3_policy

    from .jobs import task_config

    written = []
    for value in read_results(run_dir):
        folder = pathlib.Path(value["_folder"])
        if not (folder / POLICY_FILE).is_file():
            continue
        task = get_task(value["task"])
        for mode in modes:
            path = folder / HELDOUT_FILE.format(mode=mode)
            if path.is_file():
                continue
            result = evaluate_sb3_policy(
                folder / POLICY_FILE, task.name, episodes, task_config=task_config(task, mode, "analytic")
            )
            write_json_atomic(path, {**result, "mode": mode})
            written.append(path)
            if log is not None:
                log(f"held-out {mode}: {value['method']} seed {value['seed']}: {result['success_rate']:.2f}")
    return written
