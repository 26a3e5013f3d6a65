"""The method registry: every method and control the experiments run, declared once.

A `Method` says what it is called and labelled, what it is (our method, a labelled variant of it, a control
that could refute it, or a published baseline), what it is pretrained on (`Pretraining`, or None), and how
its agent is built. `compare`, `ablate`, the demo and their JSON read this table; adding a method is one
`register(Method(...))` (see the README's "where to change what").

Controls (what the human data must beat to count as having helped):

* ``greedy-z``: no network, no data: argmin over the same candidates of ‖s + a‖ in Z (knows the goal);
* ``sf-gpi-untrained``: SF-GPI on modules that took one gradient step on the human data;
* ``sf-gpi-nonhuman``: SF-GPI on modules pretrained on non-human motion at the human set's timing and speed
  (`sf_policy.adl.nonhuman`), same budget and rewards;
* ``sac-sb3``: stable-baselines3 SAC from scratch (optional extra ``sb3``);
* ``sac-her-sb3``: the same SAC with hindsight experience replay on the task's goal-conditioned view
  (sparse reward; PSM tasks only: `Method.embodiments`);
* ``sac-sb3-grasped-starts``, ``sac-her-sb3-grasped-starts``: those two with every second training episode
  started from the oracle's grasp (`diagrams.learners.grasped_starts`; grasp tasks only, run by name).

``sf-gpi-known-reward`` is today's earlier behaviour, kept as a labelled variant: φ pretrained on the goal
distance (which equals the surgical reward) and w_Surg starting from its pretrained weights.

``sf-gpi-fast`` (a labelled variant, run by name) is the method with the fast decision setting of
docs/speed-gpi.md: GPI precision 'student', a distilled ψ (`sf_policy.distill`, default one hidden layer of 128)
scoring all candidates instead of the full ψ. The student is distilled from the method's own pretrained modules
on their ADL transitions and kept beside the checkpoint (`<checkpoint>.student.pt`), made once and reused.

Probes (labelled variants, not the method): ``sf-gpi-goal-probe`` and ``sf-gpi-nonhuman-goal-probe`` fix
w_Surg at the modules' pretrained goal-distance weights and never regress it, so GPI acts on ψ alone with the
goal known: they ask whether the human modules' ψ carries more of a task's structure than the non-human
modules' does, apart from the online regression of w_Surg. On a grasp task the goal distance is measured
to the current sub-goal, which jumps away at the grasp, so those weights rate the grasp itself as a cost.
``sf-gpi-fitted-probe`` and ``sf-gpi-nonhuman-fitted-probe`` take the method's and the non-human control's
modules and fit w_Surg once, by the agent's own regression, on the task's reward along a few oracle episodes
(privileged data), then fix it: GPI on ψ with the best w that φ and those episodes give.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

from diagrams.registry import Registry
from diagrams.tasks.registry import TaskEntry
from sf_policy.adl import ACTIVITY_REWARDS, KNOWN_REWARD, NONHUMAN_ACTIVITIES

KINDS = ("ours", "variant", "control", "baseline")


@dataclass(frozen=True)
class Pretraining:
    """What a method's modules are pretrained on. `adl` is a load_adl spec; `activities` None = the profile's
    ADL set; `steps` None = the profile's pretraining steps."""

    adl: str = "builtin"
    activities: tuple | None = None
    steps: int | None = None
    reward_families: tuple = ACTIVITY_REWARDS

    def key(self) -> tuple:
        return (self.adl, self.activities, self.steps, self.reward_families)


@dataclass(frozen=True)
class Method:
    name: str
    label: str
    kind: str
    build: object  # build(spec, seed, context) -> (agent, setup stats); None for runners
    pretraining: Pretraining | None = None
    uses_transitions: bool = False  # reads the pooled ADL transitions (the ADL baselines)
    online_learner: bool = False  # trains networks at every real step (slow; scheduled first)
    # run(task entry, episodes, seed, task_config, on_episode, work_dir=None, output_dir=None) -> episode dicts;
    # work_dir: a folder for its resumable state, output_dir: for its final policy (None: it keeps none)
    runner: object = None
    description: str = ""
    embodiments: tuple = ("psm", "ecm")  # the tasks it runs on; tables show "–" elsewhere
    in_default: bool = True  # in compare's default method list (the probes are run by name)
    # Beyond the embodiment: task_filter(task entry) -> bool, described by task_scope (None: every task).
    task_filter: object = None
    task_scope: str = ""
    # The ADL trials it executes (diagrams.learners.adl_replay.ReplayData: replay or a learner's prior buffer), or None.
    # One whose data are left open takes the run's `--adl` / `--skills`.
    replay_data: object = None
    prior_kind: str | None = None  # a learner's prior buffer: diagrams.learners.adl_replay.PRIOR_KINDS
    acts_in_z: bool = False  # decides in the ADL space Z with no pretraining of its own (greedy-z)

    @property
    def needs_z(self) -> bool:
        """Whether it needs the task in the ADL space Z (TaskEntry.z_space)."""
        return self.acts_in_z or self.pretraining is not None or self.uses_transitions

    @property
    def follows_run_data(self) -> bool:
        """Whether `compare --adl / --skills` choose this method's data (its pretraining's or its replay's)."""
        if self.replay_data is not None:
            return self.replay_data.follows_run
        return self.pretraining is not None and self.pretraining.adl == "builtin"

    def runs_on(self, task: TaskEntry) -> bool:
        return (
            task.embodiment in self.embodiments
            and (task.z_space or not self.needs_z)
            and (self.task_filter is None or self.task_filter(task))
        )

    def scope(self) -> str:
        """Where it runs, for messages."""
        where = self.task_scope or f"{'/'.join(self.embodiments)} tasks"
        return f"{where} that the ADL space Z covers" if self.needs_z else where


METHODS: Registry = Registry("method")  # name -> Method


def register(method: Method) -> Method:
    METHODS.check_free(method.name)
    if method.kind not in KINDS:
        raise ValueError(f"Method.kind ({method.name}): expected one of {KINDS}, got {method.kind!r}")
    if (method.build is None) == (method.runner is None):
        raise ValueError(f"method {method.name!r}: give exactly one of build and runner")
    return METHODS.add(method.name, method)


def get_method(name: str) -> Method:
    return METHODS.lookup(name)


def method_names(kinds=KINDS, default_only: bool = False) -> tuple:
    return METHODS.names(lambda method: method.kind in kinds and (method.in_default or not default_only))


def label(name: str) -> str:
    return METHODS[name].label if name in METHODS else name


@dataclass
class BuildContext:
    """What a method's agent may be built from (the task's entry, paths from its pretraining job, the profile's
    options)."""

    task: TaskEntry
    checkpoint: str | None = None
    transitions: str | None = None
    baseline_profile: str = "quick"
    gpi_candidates: int = 256
    composition: str = "max"
    adl: str | None = None  # the run's human data (compare --adl), for the methods that follow it
    skills: tuple | None = None


# ------------------------------------------------------------------------------------------- builders
def _sf_gpi(**config_fields):
    def build(spec, seed, context: BuildContext):
        from sf_policy.agents import SFGPIAgent, SFGPIConfig
        from sf_policy.gpi import GPIConfig

        if context.checkpoint is None:
            raise ValueError("checkpoint: an SF-GPI method needs its pretrained modules")
        config = SFGPIConfig(
            gpi=GPIConfig(candidates=int(context.gpi_candidates), composition=context.composition), **config_fields
        )
        return SFGPIAgent(context.checkpoint, task_spec=spec, config=config, seed=seed), {}

    return build


def _sf_gpi_fast(spec, seed, context: BuildContext):
    """SF-GPI deciding with the distilled ψ alone (GPI precision 'student'); the student beside the checkpoint."""
    from sf_policy.agents import SFGPIAgent, SFGPIConfig
    from sf_policy.distill import distill_for_checkpoint
    from sf_policy.gpi import GPIConfig

    if context.checkpoint is None or context.transitions is None:
        raise ValueError("checkpoint/transitions: sf-gpi-fast distils ψ from its modules' ADL data; needs both")
    started = time.perf_counter()
    student, path, created = distill_for_checkpoint(context.checkpoint, context.transitions, spec)
    seconds = time.perf_counter() - started
    gpi = GPIConfig(candidates=int(context.gpi_candidates), composition=context.composition, precision="student")
    agent = SFGPIAgent(context.checkpoint, task_spec=spec, config=SFGPIConfig(gpi=gpi), seed=seed, student=student)
    report = json.loads(json.dumps(getattr(student, "report", {}), default=float))
    return agent, {"student": {"path": str(path), "created": created, "seconds": seconds, "report": report}}


# The fitted probes' w_Surg: regressed on this many oracle episodes, reset with seeds seed * stride + offset + j,
# apart from the run's own episodes (seed * stride + i, i < the episode budget).
FITTED_PROBE_EPISODES = 5
FITTED_PROBE_SEED_OFFSET = 90_000


def _fitted_probe(spec, seed, context: BuildContext):
    """SF-GPI whose w_Surg is fitted once on the task's oracle episodes (kinematic) and then fixed."""
    from diagrams.learners.oracles import oracle_transitions
    from diagrams.learners.runner import EPISODE_SEED_STRIDE

    agent, stats = _sf_gpi()(spec, seed, context)
    base = int(seed) * EPISODE_SEED_STRIDE + FITTED_PROBE_SEED_OFFSET
    data = oracle_transitions(context.task, range(base, base + FITTED_PROBE_EPISODES))
    fit = agent.fit_reward_weights(data.observations, data.actions, data.rewards)
    return agent, {
        **stats,
        "reward_fit": {**fit, "oracle_episodes": len(data.episode_seeds), "oracle_successes": data.successes},
    }


def _greedy_z(spec, seed, context: BuildContext):
    from sf_policy.adl import Representation
    from sf_policy.agents import GreedyZAgent
    from sf_policy.gpi import GPIConfig

    return GreedyZAgent(
        Representation.robot_side(spec), spec, GPIConfig(candidates=int(context.gpi_candidates)), seed=seed
    ), {}


def _baseline(name: str):
    def build(spec, seed, context: BuildContext):
        from sf_policy.baselines import make_baseline

        if name == "mbpo":
            return make_baseline("mbpo", spec, None, profile=context.baseline_profile, seed=seed), {}
        if context.checkpoint is None or context.transitions is None:
            raise ValueError(f"checkpoint/transitions: baseline {name!r} pretrains on ADL data and needs both")
        from diagrams.pipeline import load_transitions
        from sf_policy.checkpoint import load_checkpoint

        representation = load_checkpoint(context.checkpoint).make_representation()
        agent = make_baseline(name, spec, representation, profile=context.baseline_profile, seed=seed)
        started = time.perf_counter()
        stats = agent.pretrain_on_transitions(load_transitions(context.transitions))
        return agent, {
            "adl_pretraining_seconds": time.perf_counter() - started,
            "adl_pretraining": json.loads(json.dumps(stats, default=float)),
        }

    return build


def _sac_sb3(
    her: bool, grasped_starts: bool = False, prior_kind: str | None = None, data=None, guide_kind: str | None = None
):
    """The runner of an SB3 learner; with `prior_kind`, SAC+HER with a prior buffer of that kind (and `data`),
    on a grasp task with the exploration aid its plain control has (sac-her-sb3-grasped-starts); with
    `guide_kind`, SAC+HER jump-started by that guide (and `data`)."""

    def run(
        task, episodes, seed, task_config, on_episode, work_dir=None, output_dir=None, adl=None, skills=None, stats=None
    ):
        from diagrams.learners.sb3_runner import POLICY_FILE, PROGRESS_FILE, run_sb3_sac

        prior = None if prior_kind is None else {"kind": prior_kind, "data": data, "adl": adl, "skills": skills}
        jump_start = None if guide_kind is None else {"kind": guide_kind, "data": data, "adl": adl, "skills": skills}
        return run_sb3_sac(
            task.name,
            episodes,
            seed,
            task_config=task_config,
            on_episode=on_episode,
            her=her,
            grasped_starts=grasped_starts if prior is None else task.lifts_object,
            progress_path=None if work_dir is None else os.path.join(work_dir, PROGRESS_FILE),
            policy_path=None if output_dir is None else os.path.join(output_dir, POLICY_FILE),
            prior=prior,
            stats=stats,
            jump_start=jump_start,
        )

    return run


HUMAN = Pretraining()
NONHUMAN = Pretraining(adl="nonhuman", activities=NONHUMAN_ACTIVITIES)
register(
    Method(
        "sf-gpi",
        "Ours (SF-GPI)",
        "ours",
        _sf_gpi(),
        HUMAN,
        description="SF-GPI on human ADL modules; w_Surg regressed online from zero",
    )
)
register(
    Method(
        "sf-gpi-known-reward",
        "SF-GPI, known reward (not the method)",
        "variant",
        _sf_gpi(reward_prior="pretrained", ridge=10.0),
        Pretraining(reward_families=KNOWN_REWARD),
        description="modules pretrained on the goal distance (= the surgical reward), w_Surg starts there",
    )
)
register(
    Method(
        "sf-gpi-fast",
        "SF-GPI, fast decision (distilled ψ)",
        "variant",
        _sf_gpi_fast,
        HUMAN,
        uses_transitions=True,
        description="the method deciding with a distilled ψ (one hidden layer of 128) instead of the full ψ "
        "(docs/speed-gpi.md)",
        in_default=False,
    )
)
GOAL_PROBE = _sf_gpi(reward_prior="pretrained", regress=False)
register(
    Method(
        "sf-gpi-goal-probe",
        "Probe: SF-GPI, goal weights fixed, human (not the method)",
        "variant",
        GOAL_PROBE,
        Pretraining(reward_families=KNOWN_REWARD),
        description="human modules pretrained on the goal distance, w_Surg fixed at those weights (never regressed)",
        in_default=False,
    )
)
register(
    Method(
        "sf-gpi-nonhuman-goal-probe",
        "Probe: SF-GPI, goal weights fixed, non-human (not the method)",
        "variant",
        GOAL_PROBE,
        Pretraining(adl="nonhuman", activities=NONHUMAN_ACTIVITIES, reward_families=KNOWN_REWARD),
        description="non-human modules pretrained on the goal distance, w_Surg fixed at those weights",
        in_default=False,
    )
)
register(
    Method(
        "sf-gpi-fitted-probe",
        "Probe: SF-GPI, w fitted on oracle episodes, human (not the method)",
        "variant",
        _fitted_probe,
        HUMAN,
        description="the method's human modules, w_Surg regressed once on 5 oracle episodes of the task, then fixed",
        in_default=False,
    )
)
register(
    Method(
        "sf-gpi-nonhuman-fitted-probe",
        "Probe: SF-GPI, w fitted on oracle episodes, non-human (not the method)",
        "variant",
        _fitted_probe,
        NONHUMAN,
        description="the non-human control's modules, w_Surg regressed once on 5 oracle episodes, then fixed",
        in_default=False,
    )
)
register(
    Method(
        "greedy-z",
        "Greedy-Z (no network)",
        "control",
        _greedy_z,
        description="argmin over the same candidates of ||s + a|| in Z; no data, no network",
        acts_in_z=True,
    )
)
register(
    Method(
        "sf-gpi-untrained",
        "SF-GPI, untrained modules",
        "control",
        _sf_gpi(),
        Pretraining(steps=1),
        description="SF-GPI on modules after one gradient step",
    )
)
register(
    Method(
        "sf-gpi-nonhuman",
        "SF-GPI, non-human modules",
        "control",
        _sf_gpi(),
        NONHUMAN,
        description="SF-GPI on modules pretrained on Brownian walks, straight lines and random waypoints "
        "at the human set's timing and speed",
    )
)
register(
    Method(
        "sac-sb3",
        "SAC (stable-baselines3)",
        "control",
        None,
        runner=_sac_sb3(her=False),
        online_learner=True,
        description="stable-baselines3 SAC from scratch on the normalised gymnasium env",
    )
)
register(
    Method(
        "sac-her-sb3",
        "SAC+HER (stable-baselines3)",
        "control",
        None,
        runner=_sac_sb3(her=True),
        online_learner=True,
        description="stable-baselines3 SAC with hindsight replay on the goal-conditioned view (sparse reward)",
        embodiments=("psm",),
    )
)
for her, name, label in (
    (False, "sac-sb3-grasped-starts", "SAC, grasped starts (stable-baselines3)"),
    (True, "sac-her-sb3-grasped-starts", "SAC+HER, grasped starts (stable-baselines3)"),
):
    register(
        Method(
            name,
            label,
            "control",
            None,
            runner=_sac_sb3(her=her, grasped_starts=True),
            online_learner=True,
            description=f"{'sac-her-sb3' if her else 'sac-sb3'} with every second training episode started "
            "from the oracle's grasp (an exploration aid; only the own-start episodes are scored)",
            embodiments=("psm",),
            in_default=False,
            task_filter=lambda task: task.lifts_object,
            task_scope="grasp tasks (an object to lift)",
        )
    )
register(Method("mbpo", "MBPO", "baseline", _baseline("mbpo"), online_learner=True))
register(
    Method("mbpo-adl", "MBPO+ADL", "baseline", _baseline("mbpo+adl"), HUMAN, uses_transitions=True, online_learner=True)
)
register(
    Method(
        "mbpo-adl-nonhuman",
        "MBPO+ADL, non-human data",
        "control",
        _baseline("mbpo+adl"),
        NONHUMAN,
        uses_transitions=True,
        online_learner=True,
        description="MBPO+ADL pretrained on the non-human motion matched to the human set: what MBPO+ADL's gain "
        "over MBPO owes to human motion",
    )
)
register(Method("combo-adl", "COMBO (ADL)", "baseline", _baseline("combo"), HUMAN, uses_transitions=True))


# ------------------------------------------------------------------------ human motion executed on the robot
def _replay(data):
    def build(spec, seed, context: BuildContext):
        from diagrams.learners.adl_replay import replay_agent

        return replay_agent(context.task, spec, seed, data, context.adl, context.skills)

    return build


def _scripted(spec, seed, context: BuildContext):
    from diagrams.learners.adl_replay import scripted_agent

    return scripted_agent(context.task, spec, seed), {}


def _no_object(task: TaskEntry) -> bool:
    return not task.lifts_object


def _data_scope(grasp_channel: bool) -> dict:
    """Where a method that executes ADL trials runs: data without a grasp channel skip the grasp tasks."""
    if grasp_channel:
        return {}
    return {"task_filter": _no_object, "task_scope": "PSM tasks without an object to lift (no grasp channel)"}


OURS_SET = ("spoon-pick", "fork-spear", "measuring-cup-scoop-pour")
LASA_SET = ("Angle", "BendedLine", "CShape")
# (name suffix, label part, data (None: the task's own set, or the run's), whether the data have a grasp channel)
REPLAY_ARMS = (
    ("", "task's own set", None, True),
    ("-ours", "'ours' (no object)", ("builtin", OURS_SET), False),
    ("-invariants", "recorded tool poses", ("invariants", None), False),
    ("-lasa", "recorded pen paths (flat)", ("lasa", LASA_SET), False),
)


def _register_replay_arms():
    from diagrams.learners.adl_replay import ReplayData

    for suffix, words, fixed, grasp_channel in REPLAY_ARMS:
        for nonhuman in (False, True):
            data = ReplayData(nonhuman=nonhuman) if fixed is None else ReplayData(*fixed, nonhuman=nonhuman)
            kind = "non-human motion matched to the " if nonhuman else "human "
            register(
                Method(
                    f"adl-replay{'-nonhuman' if nonhuman else ''}{suffix}",
                    f"ADL replay, {'non-human matched to ' if nonhuman else ''}{words}",
                    "control",
                    _replay(data),
                    description=f"{kind}{words} trials retargeted onto each episode's start and goal and executed "
                    "open-loop (no learning)",
                    embodiments=("psm",),
                    in_default=False,
                    replay_data=data,
                    **_data_scope(grasp_channel),
                )
            )
    register(
        Method(
            "adl-replay-blend",
            "ADL replay, task's own set, blended ends (sensitivity)",
            "variant",
            _replay(ReplayData(end_rule="blend")),
            description="adl-replay with the retargeting's end rule 'blend' instead of 'step'",
            embodiments=("psm",),
            in_default=False,
            replay_data=ReplayData(end_rule="blend"),
        )
    )
    register(
        Method(
            "scripted-high-descend",
            "Scripted: stay high, then descend (no data)",
            "control",
            _scripted,
            description="a hand-written path: level at the start's height to above the goal (or object), then "
            "down; on grasp tasks close, then straight to the goal",
            embodiments=("psm",),
            in_default=False,
        )
    )


def _learner_data_arms() -> list:
    """(name suffix, kind, words, what executes it, its ReplayData) of the arms a learner is given motion from,
    as a prior buffer or as a jump start's guide."""
    from diagrams.learners.adl_replay import ReplayData

    return [
        ("", "ours", "human, task's own set", "replay", ReplayData()),
        ("-ours", "ours", "human 'ours' (no object)", "replay", ReplayData("builtin", OURS_SET)),
        ("-invariants", "ours", "recorded tool poses", "replay", ReplayData("invariants")),
        ("-lasa", "variant", "recorded pen paths (flat)", "replay", ReplayData("lasa", LASA_SET)),
        ("-nonhuman", "control", "non-human matched to the task's own set", "replay", ReplayData(nonhuman=True)),
        ("-nonhuman-ours", "control", "non-human matched to 'ours'", "replay", ReplayData("builtin", OURS_SET, True)),
        ("-random", "control", "random actions", "random", None),
        ("-scripted", "control", "scripted stay-high-then-descend (no data)", "scripted", None),
        ("-oracle", "control", "the task's oracle (privileged)", "oracle", None),
    ]


def _register_prior_learners():
    arms = _learner_data_arms()
    for suffix, kind, words, prior_kind, data in arms:
        grasp_channel = suffix not in ("-ours", "-invariants", "-lasa", "-nonhuman-ours")
        register(
            Method(
                f"sac-her-sb3-adl-prior{suffix}" if prior_kind == "replay" else f"sac-her-sb3-prior{suffix}",
                f"SAC+HER, prior: {words}",
                kind,
                None,
                runner=_sac_sb3(her=True, prior_kind=prior_kind, data=data),
                online_learner=True,
                description=f"sac-her-sb3 unchanged, plus half of every batch from a frozen buffer of {words} "
                "episodes executed in the env (RLPD-style); on grasp tasks with every second episode from the "
                "oracle's grasp, as sac-her-sb3-grasped-starts",
                embodiments=("psm",),
                in_default=False,
                replay_data=data,
                prior_kind=prior_kind,
                **_data_scope(grasp_channel),
            )
        )


def _register_jump_start_learners():
    guided = ("-ours", "-invariants", "-nonhuman-ours", "-scripted")  # reach tasks: paths without a grasp
    arms = [arm for arm in _learner_data_arms() if arm[0] in guided]
    for suffix, kind, words, guide_kind, data in arms:
        register(
            Method(
                f"sac-her-sb3-jump-start{suffix}",
                f"SAC+HER, jump start: {words}",
                kind,
                None,
                runner=_sac_sb3(her=True, guide_kind=guide_kind, data=data),
                online_learner=True,
                description=f"sac-her-sb3 unchanged; every second episode a path of {words} rolls it in over a "
                "shrinking part of the path (JSRL-style curriculum) and is not recorded, the others are the "
                "learner alone from the task's start",
                embodiments=("psm",),
                in_default=False,
                replay_data=data,
                **_data_scope(False),
            )
        )


_register_replay_arms()
_register_prior_learners()
_register_jump_start_learners()
