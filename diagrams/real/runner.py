"""`RealRun`: one ``dvrk-sf real`` run of a real task's protocol (`diagrams.real.protocols`) on the rig,
with its log, safety monitor, final hold, summary and figures.

The run is one Diagram (`diagrams.deployment.PolicyDeployment`): the task's diagram on the rig's station
and the policy LeafSystem, advanced by its Simulator. Each step's record is written by the publish at the end
of the step; an arm fault or a stopped stream stops the simulator through its monitor, and the run ends
with a hold."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import numpy as np

from diagrams.deployment import DeploymentStopped, PolicyDeployment
from diagrams.files import write_text_atomic
from diagrams.real.config import RealConfig
from diagrams.real.log import RunLog, plain
from diagrams.real.policies import make_policy, resolve_checkpoint
from diagrams.real.protocols import PROTOCOLS, REAL_TASKS, RunStopped
from diagrams.real.rig import open_arms
from dvrk_drake.hardware_station import start_hardware
from dvrk_drake.safety import SafetyFilter


def station_counts(task) -> dict:
    """The hardware station's counts per arm in the task's Context ({} on a simulated station)."""
    counts = getattr(task.station, "interventions_in", None)
    return {} if counts is None else counts(task.context)


class _Monitor:
    """Logs what changed since the last look: safety interventions (with the filter's details), the
    station's refusals, operating states; reports an arm fault."""

    def __init__(self, task, log: RunLog):
        self.task, self.log = task, log
        self.filters = [s for s in task.diagram.GetSystems() if isinstance(s, SafetyFilter)]
        self._filter_seen = {f.get_name(): 0.0 for f in self.filters}
        self._station_counts = {}
        self._states = {}
        self.interventions = {}

    def check(self, **where) -> None:
        task = self.task
        for safety in self.filters:
            name = safety.get_name()
            for entry in safety.intervention_log(task.context):
                if entry.time > self._filter_seen[name]:
                    self.log.write(
                        "intervention", source=name, kind=entry.kind, time=entry.time, detail=entry.detail, **where
                    )
                    self.interventions[f"{name}/{entry.kind}"] = self.interventions.get(f"{name}/{entry.kind}", 0) + 1
            entries = safety.intervention_log(task.context)
            if entries:
                self._filter_seen[name] = max(self._filter_seen[name], entries[-1].time)
        for label, counts in station_counts(task).items():
            for kind, count in counts.items():
                key = f"station_{label}/{kind}"
                seen = self._station_counts.get(key, 0)
                new = count - seen if count >= seen else count  # the counts restart with each reset
                self._station_counts[key] = count
                if new > 0 and kind not in ("sent", "ticks_ready"):
                    self.log.write("intervention", source=f"station_{label}", kind=kind, count=new, **where)
                    self.interventions[key] = self.interventions.get(key, 0) + new
        for label, arm in getattr(task.station, "arms", {}).items():
            state, stamp = arm.operating_state_info(extra=True)
            summary = (
                None if state is None else {"state": state.state, "is_homed": state.is_homed, "is_busy": state.is_busy}
            )
            if summary != self._states.get(label):
                self.log.write(
                    "operating_state", arm=arm.name, dvrk_time=stamp, **(summary or {"state": None}), **where
                )
                self._states[label] = summary


def accept_every_prompt(message: str) -> str:
    """Enter at every prompt (planned gauze positions accepted), printing what was asked."""
    print(f"{message}: [accepted]", flush=True)
    return ""


def arm_faulted(task) -> bool:
    """The station's ``arm_fault`` is set (a NaN counts as a fault)."""
    return bool(not task.station_output("arm_fault")[0] <= 0.5)


class RealRun:
    """One ``dvrk-sf real`` run: opens the arms (binding their client ports), builds the task on the hardware
    station, starts the hardware, runs the protocol in real time, writes the log, the figures and a summary.

    ``prompt(message) -> str`` asks the operator (default: `input` on hardware; a simulated rig has no one to
    ask, so `accept_every_prompt`); ``on_step(record)`` sees every step record (from the diagram's end-of-step
    publish); ``camera_factory`` replaces the station's camera for the ECM tasks (see RealEcmTask).
    """

    def __init__(
        self,
        config: RealConfig,
        task: str,
        run_dir,
        *,
        prompt=None,
        on_step=None,
        camera_factory=None,
        meshcat=None,
        config_dir=None,
    ):
        if task not in PROTOCOLS:
            raise ValueError(f"task: expected one of {REAL_TASKS}, got {task!r}")
        self.config = config.validate()
        self.protocol = PROTOCOLS[task](self.config)
        self.checkpoint = resolve_checkpoint(config.policy, config_dir)
        self.task_name = task
        self.run_dir = pathlib.Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.prompt = prompt or (input if config.scenario.hardware else accept_every_prompt)
        self.on_step = on_step
        self.camera_factory = camera_factory
        self.meshcat = meshcat
        self.config_dir = config_dir
        self.log = RunLog(self.run_dir / "log.jsonl", fsync=config.fsync)
        self.log.write("run_start", task=task, seed=config.seed, config=dataclasses.asdict(config))
        try:
            self.arms = open_arms(config.scenario, self.log)
        except Exception as error:
            self.log.write("run_end", status="error", error=str(error))
            self.log.close()
            raise
        self.ports = {label: getattr(arm.transport, "port", None) for label, arm in self.arms.items()}
        self.task = None
        self.deployment = None
        self._labels, self._phase = {}, "policy"

    # -- helpers

    def ask(self, message: str) -> str:
        self.log.write("prompt", message=message)
        try:
            answer = self.prompt(message)
        except EOFError:
            raise RunStopped("stopped", "the operator ended the run (end of input at a prompt)") from None
        answer = "" if answer is None else str(answer).strip()
        self.log.write("prompt_answer", message=message, answer=answer)
        if answer.lower() in ("q", "quit", "stop"):
            raise RunStopped("stopped", f"the operator ended the run at: {message}")
        return answer

    def _hold_all(self, reason: str) -> None:
        """Stop every arm where it is (dVRK `hold`); errors are logged, never raised."""
        for arm in self.arms.values():
            try:
                arm.hold()
                self.log.write("hold_sent", arm=arm.name, reason=reason)
            except (OSError, ConnectionError) as error:
                self.log.write("hold_failed", arm=arm.name, reason=reason, error=str(error))

    def _arm_state(self) -> dict:
        task, state = self.task, {}
        if "psm" in self.arms:
            state["psm_q"] = task.station_output("psm_position_measured")
            state["jaw"] = float(task.station_output("psm_jaw_measured")[0])
        if "ecm" in self.arms:
            state["ecm_q"] = task.station_output("ecm_position_measured")
        return state

    def run_policy(self, labels: dict, max_steps: int) -> list[dict]:
        """The policy drives the task for up to `max_steps` steps (one advance of the diagram; the protocol's
        `episode_end` ends it early); returns the steps' records. Raises RunStopped on an arm fault."""
        return self._advance(labels, "policy", max_steps, acting=True)

    def hold(self, labels: dict, phase: str, max_steps: int, stop=None) -> list[dict]:
        """Zero increments (the policy paused) for up to `max_steps` steps, or until ``stop(record)``."""
        return self._advance(labels, phase, max_steps, acting=False, stop=stop)

    def _advance(self, labels, phase, max_steps, *, acting, stop=None):
        self._labels, self._phase = dict(labels), phase
        try:
            return self.deployment.run(max_steps, acting=acting, stop=stop)
        except DeploymentStopped:
            self._fault(labels)

    def _step_record(self, step: int, time: float) -> dict:
        """The record of the step that ends now (called by the diagram's end-of-step publish): logged, shown
        to ``on_step``, and what changed since the last step logged."""
        task, labels = self.task, self._labels
        signals = task.finish_step()  # the task's per-step bookkeeping
        observation, info = task.observation(signals), task.info_from(signals)
        record = {
            "phase": self._phase,
            "step": task.steps,
            "sim_time": time,
            "action": self.deployment.action(),
            "observation": observation,
            "reward": task.reward(signals),
            "distance": info["distance"],
            "success": info["success"],
            **labels,
            **self._arm_state(),
        }
        if task.spec.embodiment == "psm":
            record["jaw_tip"] = task.jaw_tip()
        else:
            record["in_view"] = info.get("in_view", True)
            record["normalised_error"] = task.normalised_error(signals)
        self.log.write("step", **record)
        if self._phase == "policy" and not np.all(np.isfinite(observation)):
            self.log.write("target_not_found", what="observation not finite: the policy holds (zero action)", **labels)
        if self.on_step is not None:
            self.on_step(record)
        self.monitor.check(step=task.steps, **labels)
        return record

    def _stop_check(self, context) -> str:
        """The simulator monitor's check: an arm fault (or a stream the station stopped) stops the run now."""
        return "arm fault" if arm_faulted(self.task) else ""

    def _fault(self, labels: dict):
        self.monitor.check(**labels)  # what changed up to the fault (the operating state among it)
        details = {}
        for label, arm in self.arms.items():
            details[arm.name] = arm.operating_state()
        stale = self.task.station.stop_reason(self.task.context) if hasattr(self.task.station, "stop_reason") else ""
        what = stale or (
            "an arm reported a fault; the station holds every command (no servo goal is sent while "
            "an arm is not ENABLED and homed) and the run stops"
        )
        self.log.write(
            "stale" if stale else "fault",
            arms=details,
            what=what,
            station_interventions=station_counts(self.task),
            safety=[{f.get_name(): f.intervention_counts(self.task.context)} for f in self.monitor.filters],
            **labels,
            **self._arm_state(),
        )
        if stale:
            raise RunStopped("stale", f"stopped, the measurement stream is stale: {stale}")
        raise RunStopped("fault", f"arm fault: {details}")

    # -- building

    def _build(self):
        task = self.protocol.build(self.arms, self.camera_factory, self.meshcat)
        self.task = task
        self.monitor = _Monitor(task, self.log)
        return task

    # -- the whole run

    def run(self) -> dict:
        """Build, start the hardware, run the protocol; returns the summary (also in summary.json).
        summary['status']: 'completed', 'fault', 'stale' (the measurements stopped coming: the station held and
        disabled the arm), 'stopped' (operator), 'interrupted' (Ctrl-C) or 'error'."""
        status, message = "completed", ""
        try:
            task = self._build()
            self.log.write("hardware_starting", arms={a.name: self.ports.get(label) for label, a in self.arms.items()})
            if self.config.scenario.hardware:
                start_hardware(task.station)
            self.monitor.check(phase="start")
            self.log.write("hardware_ready")
            rng = np.random.default_rng(self.config.seed)
            agent = make_policy(self.config.policy, task, self.config.seed, self.config_dir)
            policy = self.config.policy
            self.deployment = PolicyDeployment(
                task,
                agent,
                learn_online=policy.kind == "sf-gpi" and policy.learn_online,
                episode_end=self.protocol.episode_end(task),
                on_step=self._step_record,
                stop_check=self._stop_check,
            )
            self.deployment.simulator.set_target_realtime_rate(self.config.realtime_rate)
            self.log.write(
                "policy",
                kind=self.config.policy.kind,
                checkpoint=self.checkpoint,
                learn_online=self.config.policy.learn_online,
            )
            self.protocol.run(self, rng, agent)
        except KeyboardInterrupt:
            status, message = "interrupted", "Ctrl-C: every arm told to hold"
        except RunStopped as stop:
            status, message = stop.status, str(stop)
        except Exception as error:
            faulted = {arm.name: arm.operating_state() for arm in self.arms.values() if arm.is_fault()}
            if faulted:  # e.g. a reset move that timed out because the arm faulted on the way
                status, message = "fault", f"arm fault during {type(error).__name__}: {error}"
                self.log.write("fault", arms=faulted, what=message)
            else:  # log it, stop the arms, then let the caller see it
                status, message = "error", f"{type(error).__name__}: {error}"
                self.log.write("error", what=message)
                self._finish(status, message)
                raise
        return self._finish(status, message)

    def _finish(self, status: str, message: str) -> dict:
        """Hold every arm (whatever the status: a completed run ends still too), then log and summarise."""
        if status == "completed":  # let the arm apply the last goal streamed, which a hold would discard
            time.sleep(2 * self.config.scenario.driver.servo_period if self.config.scenario.hardware else 0.0)
        self._hold_all(f"run end: {status}")
        summary = {
            "task": self.task_name,
            "status": status,
            "message": message,
            "run_dir": str(self.run_dir),
            "seed": self.config.seed,
            "policy": self.config.policy.kind,
            "figures": [],
        }
        try:
            summary.update(self.protocol.summary())
            summary["figures"] = self.protocol.figures(self.run_dir)
        except Exception as error:  # a plotting problem must not hide the run's outcome
            summary["plot_error"] = f"{type(error).__name__}: {error}"
        if self.task is not None:
            summary["interventions"] = dict(self.monitor.interventions)
            summary["station_interventions"] = station_counts(self.task)
        self.log.write("run_end", **summary)
        write_text_atomic(self.run_dir / "summary.json", json.dumps(plain(summary), allow_nan=False, indent=1))
        self.close()
        return summary

    def close(self) -> None:
        if self.task is not None:
            if self.config.scenario.hardware:  # the hardware station owns the arms' sockets and the camera
                self.task.station.close()
            self.task = None
        else:
            for arm in self.arms.values():
                arm.close()
        self.log.close()


def default_run_dir(config: RealConfig, task: str) -> pathlib.Path:
    """<run_root>/<task>-<UTC date-time> (a suffix keeps it unique)."""
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    base = pathlib.Path(config.run_root) / f"{task}-{stamp}"
    candidate, k = base, 1
    while candidate.exists():
        candidate, k = base.with_name(f"{base.name}-{k}"), k + 1
    return candidate
