"""One protocol class per real task (paper C.3): how it builds its task diagram on the rig, when an episode
ends, runs its trials through a `diagrams.real.runner.RealRun` (each trial one advance of the deployed diagram,
the policy LeafSystem inside it), and summarises and plots them. `PROTOCOLS` maps each real task name to its
class; adding a real task is one class here and one entry there."""

from __future__ import annotations

import abc

import numpy as np

from diagrams.real.config import RealConfig
from diagrams.real.figures import plot_error_over_time, plot_grasp_grid
from diagrams.real.tasks import RealEcmTask, RealPsmGraspTask
from diagrams.registry import Registry
from dvrk_drake import kinematics

# A jaw motion may take this many times jaw_steps while it keeps closing in by this fraction of the goal
# tolerance a step (a stalled jaw, e.g. on tissue, ends after jaw_steps).
JAW_PATIENCE = 10
JAW_PROGRESS = 0.1


class RunStopped(Exception):
    """The run ended early: an arm fault, a stale stream, or the operator ended it at a prompt."""

    def __init__(self, status: str, message: str):
        super().__init__(message)
        self.status = status


class RealProtocol(abc.ABC):
    """A real task's protocol. `run(real_run, rng, agent)` fills ``results``; `summary` and `figures`
    report them (both empty before any trial ran)."""

    name = ""

    def __init__(self, config: RealConfig):
        self.config = config
        self.results: dict = {}

    @abc.abstractmethod
    def build(self, arms: dict, camera_factory=None, meshcat=None):
        """The task diagram on the rig (``config.scenario``), with the opened ``arms``."""

    @abc.abstractmethod
    def episode_end(self, task):
        """``ended(task_signals) -> bool``: when a trial's policy phase ends (its last transition terminal), or
        None when only its step budget ends it."""

    @abc.abstractmethod
    def run(self, real_run, rng: np.random.Generator, agent) -> None:
        """Every trial, through ``real_run`` (its task, ask, run_policy, hold and log)."""

    @abc.abstractmethod
    def summary(self) -> dict:
        """The summary's task-specific numbers."""

    @abc.abstractmethod
    def figures(self, run_dir) -> list[str]:
        """The figures' paths, written into ``run_dir``."""


class PsmReachGraspProtocol(RealProtocol):
    """``psm-reach-grasp`` (Fig. 9): ``gauze_count`` positions x ``attempts`` attempts x at most ``max_steps``
    steps; a grasp counts only if the jaw really closed with the tip within ``success_threshold``."""

    name = "psm-reach-grasp"

    def build(self, arms, camera_factory=None, meshcat=None):
        return RealPsmGraspTask(self.config.psm_grasp, self.config.scenario, arms, meshcat)

    def episode_end(self, task):
        grasp_distance = self.config.psm_grasp.grasp_distance
        return lambda signals: task.info_from(signals)["distance"] < grasp_distance

    def run(self, real_run, rng, agent):
        o = self.config.psm_grasp
        planned = np.column_stack(
            [
                rng.uniform(o.gauze_area[0], o.gauze_area[1], o.gauze_count),
                rng.uniform(o.gauze_area[2], o.gauze_area[3], o.gauze_count),
                np.full(o.gauze_count, o.gauze_z),
            ]
        )
        success = np.full((o.gauze_count, o.attempts), np.nan)
        distance = np.full((o.gauze_count, o.attempts), np.nan)
        self.results = {"success": success, "distance": distance, "gauze": []}
        for g in range(o.gauze_count):
            gauze = self._gauze_position(real_run, g, planned[g])
            self.results["gauze"].append(None if gauze is None else gauze.tolist())
            for a in range(o.attempts):
                if a > 0 and o.prompt_between_attempts:
                    real_run.ask(f"Put gauze {g + 1}/{o.gauze_count} back at its place; press Enter")
                labels = {"gauze_index": g, "attempt": a}
                outcome = self._attempt(real_run, rng, agent, gauze, labels)
                success[g, a], distance[g, a] = float(outcome["success"]), outcome["distance"]
                gauze = outcome["gauze"]
                if self.results["gauze"][g] is None:  # measured by the camera in the first attempt
                    self.results["gauze"][g] = gauze
                real_run.log.write("attempt", **labels, **outcome)
                real_run.log.sync()

    def _gauze_position(self, real_run, index: int, planned: np.ndarray):
        o = self.config.psm_grasp
        n = o.gauze_count
        if o.gauze_source in ("planned", "operator"):
            if o.gauze_source == "planned":
                message = (
                    f"Place gauze {index + 1}/{n} with its centre at x={planned[0]:.4f}, y={planned[1]:.4f} m "
                    f"(world). Press Enter when done, or type the measured centre 'x y [z]'"
                )
            else:
                message = f"Place gauze {index + 1}/{n} on the tray and type its centre 'x y [z]' (world, m)"
            for _ in range(3):
                answer = real_run.ask(message)
                if not answer and o.gauze_source == "planned":
                    return planned.copy()
                try:
                    return parse_position(answer, o.gauze_z)
                except ValueError as error:
                    real_run.log.write("prompt_rejected", error=str(error))
            raise RunStopped("stopped", "no valid gauze position entered in 3 tries")
        real_run.ask(f"Place gauze {index + 1}/{n} in the camera's view; press Enter")
        return None  # measured in the image after the arm reached its start pose

    def _attempt(self, real_run, rng, agent, gauze, labels):
        task, o = real_run.task, self.config.psm_grasp
        if gauze is None or o.gauze_source == "camera":
            task.gauze_position = (
                gauze
                if gauze is not None
                else np.array([np.mean(o.gauze_area[:2]), np.mean(o.gauze_area[2:]), o.gauze_z])
            )
            task.reset(rng)
            for attempt in range(3):
                try:
                    gauze = task.gauze_from_camera()
                    break
                except ValueError as error:
                    real_run.log.write("gauze_not_measured", error=str(error), **labels)
                    if attempt == 2:
                        raise RunStopped("stopped", f"the gauze could not be measured: {error}") from None
                    real_run.ask("No gauze found in the ECM image; adjust it and press Enter")
            task.set_gauze(gauze)
        else:
            task.gauze_position = np.asarray(gauze, float)
            task.reset(rng)
        real_run.log.write("attempt_start", gauze=gauze, goal=task.goal(), jaw_tip=task.jaw_tip(), **labels)
        agent.reset(seed=int(rng.integers(2**31)))
        records = real_run.run_policy(labels, o.max_steps)
        distance = records[-1]["distance"] if records else task.info_from(task.signals())["distance"]
        triggered = bool(distance < o.grasp_distance)
        outcome = {
            "steps": len(records),
            "grasp_triggered": triggered,
            "reach_distance": float(distance),
            "gauze": np.asarray(gauze, float).tolist(),
            "agent": agent.end_episode(),
        }
        if triggered:
            opened = self._move_jaw(real_run, o.jaw_open, "grasp_open", labels)
            closed = self._move_jaw(real_run, o.jaw_closed, "grasp_close", labels)
            real_run.log.write("grasp", opened=opened, closed=closed, jaw=task.jaw(), **labels)
            outcome.update(jaw_opened=opened, jaw_closed=closed)
        outcome["distance"] = task.gauze_distance()
        # A grasp counts only if the jaw really closed on the gauze.
        outcome["success"] = bool(triggered and outcome.get("jaw_closed") and outcome["distance"] < o.success_threshold)
        if triggered and o.release_after_grasp:
            self._move_jaw(real_run, o.jaw_open, "release", labels)
        return outcome

    def _move_jaw(self, real_run, angle: float, phase: str, labels) -> bool:
        """Command the jaw and hold the arm (zero increments) until the jaw gets there. It may take as long as
        it keeps closing in (a loaded host streams, and so steps the capped jaw, less often); ``jaw_steps``
        steps in a row without progress, or `JAW_PATIENCE` x jaw_steps in all, and it has not."""
        task, tolerance = real_run.task, kinematics.PSM_MODEL.goal_tolerance
        task.set_jaw(angle)
        progress = {"best": abs(task.jaw() - angle), "stalled": 0, "reached": False}

        def reached_or_stalled(_record) -> bool:
            error = abs(task.jaw() - angle)  # the state at the end of the step the record is of
            if error < tolerance:
                progress["reached"] = True
                return True
            progress["stalled"] = 0 if error < progress["best"] - JAW_PROGRESS * tolerance else progress["stalled"] + 1
            progress["best"] = min(progress["best"], error)
            return progress["stalled"] >= self.config.psm_grasp.jaw_steps

        real_run.hold(labels, phase, JAW_PATIENCE * self.config.psm_grasp.jaw_steps, reached_or_stalled)
        if progress["reached"]:
            return True
        real_run.log.write("jaw_not_reached", phase=phase, goal=angle, jaw=task.jaw(), **labels)
        return False

    def summary(self) -> dict:
        if not self.results:
            return {}
        success = self.results["success"]
        done = np.isfinite(success)
        return {
            "attempts_done": int(done.sum()),
            "success_rate": float(np.nanmean(success)) if done.any() else None,
            "successes_per_gauze": [int(np.nansum(row)) for row in success],
            "gauze_positions": self.results["gauze"],
            "final_distance_m": self.results["distance"].tolist(),
        }

    def figures(self, run_dir) -> list[str]:
        if not self.results:
            return []
        r = self.results
        return [
            str(
                plot_grasp_grid(
                    r["success"], r["distance"], self.config.psm_grasp.success_threshold, run_dir / "fig9_psm_grasp.png"
                )
            )
        ]


class _EcmProtocol(RealProtocol):
    """ECM centring of a detected blob from randomised start joints, trial by trial."""

    moving = False

    @property
    @abc.abstractmethod
    def options(self):
        """This task's options in the RealConfig."""

    @abc.abstractmethod
    def _trials(self) -> tuple[int, int]:
        """(number of trials, steps per trial)."""

    @abc.abstractmethod
    def _start_prompt(self, trial: int, count: int) -> str:
        """What the operator is asked before each trial."""

    def build(self, arms, camera_factory=None, meshcat=None):
        return RealEcmTask(self.options, self.moving, self.config.scenario, arms, camera_factory, meshcat)

    def episode_end(self, task):
        if self.moving:  # tracking runs its steps whatever happens
            return None

        def centred(signals) -> bool:
            info = task.info_from(signals)
            return bool(info["success"] and info.get("in_view", True))

        return centred

    def run(self, real_run, rng, agent):
        task, options, moving = real_run.task, self.options, self.moving
        count, steps_max = self._trials()
        self.results = {"distance": [], "normalised": [], "time": [], "success": [], "steps": [], "score": []}
        lower, upper = kinematics.ECM_LIMITS
        for trial in range(count):
            if options.prompt_each_trial:
                real_run.ask(self._start_prompt(trial, count))
            offset = rng.uniform(-options.start_offset, options.start_offset, 2)
            task.start_q = np.clip(np.asarray(options.start_ecm_q, float) + np.r_[offset, 0.0, 0.0], lower, upper)
            labels = {"trial": trial}
            _, info = task.reset(rng)
            start_error = task.normalised_error(task.signals())
            real_run.log.write(
                "trial_start",
                start_ecm_q=task.start_q,
                distance=info["distance"],
                normalised_error=start_error,
                in_view=info["in_view"],
                **labels,
            )
            agent.reset(seed=int(rng.integers(2**31)))
            # The series start with the view at reset (time 0 of the trial's plot).
            distances, normalised, times = (
                [info["distance"]],
                [float(np.linalg.norm(start_error))],
                [task.context.get_time()],
            )
            tracked, reached = 0, False
            for record in real_run.run_policy(labels, steps_max):
                distances.append(record["distance"])
                normalised.append(float(np.linalg.norm(record["normalised_error"])))
                times.append(record["sim_time"])
                success = bool(record["success"] and record["in_view"])
                tracked += int(success)
                reached = reached or success
            agent_stats = agent.end_episode()
            steps = len(distances) - 1
            score = tracked / steps if moving else float(reached)
            for key, value in (
                ("distance", distances),
                ("normalised", normalised),
                ("time", times),
                ("success", reached),
                ("steps", steps),
                ("score", score),
            ):
                self.results[key].append(value)
            real_run.log.write(
                "trial",
                **labels,
                success=reached,
                steps=steps,
                score=score,
                final_distance=distances[-1],
                agent=agent_stats,
                mean_normalised_distance=float(np.nanmean(normalised[1:])) if steps else None,
            )
            real_run.log.sync()

    # The figure: (file name, title, y label, the series plotted, legend label, threshold line or None).
    figure: tuple = ()

    def figures(self, run_dir) -> list[str]:
        if not self.results:
            return []
        name, title, ylabel, series, label, threshold = self.figure
        return [
            str(
                plot_error_over_time(
                    self.results["time"],
                    self.results[series],
                    run_dir / name,
                    title,
                    ylabel,
                    label,
                    threshold=threshold,
                )
            )
        ]

    def summary(self) -> dict:
        r = self.results
        if not r:
            return {}
        return {
            "trials_done": len(r["success"]),
            "successes": int(sum(r["success"])),
            "steps": r["steps"],
            "score": r["score"],
        }


class EcmLocalizeProtocol(_EcmProtocol):
    """``ecm-localize`` (Fig. 10): centre a gauze pad, success ||s_t - c|| <= 25 px, ``trials`` trials."""

    name = "ecm-localize"

    @property
    def options(self):
        return self.config.ecm_localize

    @property
    def figure(self):
        return (
            "fig10_ecm_localize.png",
            "ECM localise gauze: centroid error per trial",
            "pixel distance to centre (px)",
            "distance",
            "trial",
            self.options.success_threshold,
        )

    def _trials(self):
        return self.options.trials, self.options.max_steps

    def _start_prompt(self, trial, count):
        return f"Trial {trial + 1}/{count}: move the gauze to a new place in view; press Enter to start"


class EcmTrackToolProtocol(_EcmProtocol):
    """``ecm-track-tool`` (Fig. 11): keep a coloured label on a moving tool near the image centre for ``runs``
    runs of ``steps`` steps; the per-frame normalised pixel distance is logged and plotted."""

    name = "ecm-track-tool"
    moving = True
    figure = (
        "fig11_ecm_track_tool.png",
        "ECM track moving tool: normalised pixel distance per frame",
        "normalised pixel distance",
        "normalised",
        "run",
        None,
    )

    @property
    def options(self):
        return self.config.ecm_track

    def _trials(self):
        return self.options.runs, self.options.steps

    def _start_prompt(self, trial, count):
        return f"Run {trial + 1}/{count}: start moving the labelled tool slowly in view; press Enter to start"

    def summary(self) -> dict:
        out = super().summary()
        if out:  # per frame of the run (the reset view excluded), as Fig. 11 averages it
            out["mean_normalised_distance_per_run"] = [
                float(np.nanmean(n[1:])) if len(n) > 1 else None for n in self.results["normalised"]
            ]
        return out


PROTOCOLS: Registry = Registry("real task")  # name -> RealProtocol subclass
for _protocol in (PsmReachGraspProtocol, EcmLocalizeProtocol, EcmTrackToolProtocol):
    PROTOCOLS.add(_protocol.name, _protocol)
REAL_TASKS = tuple(PROTOCOLS)


def parse_position(text: str, default_z: float) -> np.ndarray:
    """An operator's 'x y [z]' (world, m; z defaults to `default_z`)."""
    parts = text.replace(",", " ").split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"gauze position: expected 'x y [z]' in metres, got {text!r}") from None
    if len(values) not in (2, 3) or not np.all(np.isfinite(values)):
        raise ValueError(f"gauze position: expected 2 or 3 finite numbers 'x y [z]' (m), got {text!r}")
    return np.array(values if len(values) == 3 else [*values, default_z], float)
