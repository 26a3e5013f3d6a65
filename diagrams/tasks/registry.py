"""The task registry: every simulated task declared once.

A `TaskEntry` names the task, its gymnasium id, label and embodiment, whether it has a vision option, and
where its config class, builder (a `diagrams.tasks.base.SimTask` subclass), TaskSpec function and oracle
live. `diagrams.tasks` (task_names, default_config, make_task, task_spec), `diagrams.ENV_IDS` and the
gymnasium registrations, `diagrams.learners.oracles` and `diagrams.envs` read this table; adding a task is one
module in `diagrams/tasks/` plus one `register(TaskEntry(...))` line below.

References are "module:attribute" strings imported on first use, so reading the table (``import
diagrams`` registers the gymnasium ids) imports no Drake.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import import_module

from diagrams.registry import Registry

EMBODIMENTS = ("psm", "ecm")
TIERS = ("paper", "extended")  # the paper's three tasks (C.2) | the harder tier


GOAL_ACHIEVERS = ("tip", "target")


@dataclass(frozen=True)
class GoalInterface:
    """How a PSM task reads as a goal-conditioned problem (diagrams.envs.goal, for hindsight replay): what
    reaches its goal ('tip': the jaw tip, 'target': the scene's object, the gauze or the needle) and which of
    its observation components [start, stop) are goal-free context (not relative to the goal)."""

    achieved: str
    context: tuple = (3, 3)


@dataclass(frozen=True)
class TaskEntry:
    name: str
    env_id: str  # gymnasium id, registered by `import diagrams`
    label: str  # for tables and plots
    embodiment: str  # 'psm' | 'ecm'
    config_class: str  # "module:Class" of the typed config
    builder: str  # "module:Class", Class(config, meshcat=None, station_factory=None) -> SimTask
    spec: str  # "module:function", function(name, config) -> TaskSpec
    oracle: str  # "module:Class", Class(task, gain) with act(observation) -> action
    max_episode_steps: int  # the default config's (gym.make's TimeLimit; a test checks they agree)
    config_defaults: dict = field(default_factory=dict)  # the default config = config_class(**config_defaults)
    fixed_fields: tuple = ()  # config fields that identify the task: a config must keep their defaults
    vision: bool = False  # has the 'analytic' | 'rendered' vision option
    tier: str = "paper"
    # The ADL set (sf_policy.adl.adl_set) whose activities the task maps onto; None: the caller's (the
    # paper's 'ours' by default). The grasp tasks need activities that carry the grasp channel.
    adl_set: str | None = None
    goal: GoalInterface | None = None  # None: not goal-conditioned (the ECM tasks)
    # Whether the ADL representation Z (sf_policy.adl.representation: tip - goal, or the image Jacobian's pixel
    # space) covers the task; the methods that act in Z (SF-GPI, greedy-z, the ADL baselines) skip one it does not.
    z_space: bool = True
    surrol_id: str | None = None  # SurRoL's gym id of the matching task (dvrk-sf bench surrol); None: it has none
    # "module:function", function(task_spec) -> rule(observation) -> {action index: value}: how a path follower
    # (adl-replay, the scripted reference) sets the extra actions beyond the tip and the jaw; None: they stay 0.
    wrist_rule: str | None = None
    # Episodes per run under each experiment profile (diagrams.experiments.profiles, by name): the comparison's,
    # the ablations'; and the demo's. 'paper' is Table 2's; the harder tier's are the project's own (the paper
    # has no such tasks). 'quick' leaves MBPO room to converge after its 5000-step random warm-up (about 17 PSM,
    # 34 ECM static and 7 ECM tracking episodes) plus the metrics' 10-episode window.
    episodes: dict = field(default_factory=lambda: {"paper": 200, "quick": 45})
    ablation_episodes: dict = field(default_factory=lambda: {"paper": 200, "quick": 15})
    demo_episodes: int = 10

    @property
    def lifts_object(self) -> bool:
        """Whether an object the jaw must grasp reaches the goal (the grasp tasks)."""
        return self.goal is not None and self.goal.achieved == "target"

    def adl_set_or(self, default: str = "ours") -> str:
        """The ADL set the task maps onto (`adl_set`), else `default`."""
        return self.adl_set or default

    def config_type(self) -> type:
        return _load(self.config_class)

    def make_wrist_rule(self, task_spec):
        """The task's rule for a path follower's extra actions (`wrist_rule`), or None."""
        return None if self.wrist_rule is None else _load(self.wrist_rule)(task_spec)

    def default_config(self):
        return self.config_type()(**self.config_defaults)

    def check_config(self, config) -> None:
        """Raise ValueError unless `config` is this task's config class with its identifying fields."""
        expected = self.config_type()
        if not isinstance(config, expected):
            raise ValueError(f"config: task {self.name!r} takes a {expected.__name__}, got {type(config).__name__}")
        for name in self.fixed_fields:
            if getattr(config, name) != self.config_defaults[name]:
                raise ValueError(
                    f"config.{name}: task {self.name!r} needs {name}={self.config_defaults[name]!r}, "
                    f"got {getattr(config, name)!r}"
                )

    def build(self, config=None, meshcat=None, station_factory=None):
        config = self.default_config() if config is None else config
        self.check_config(config)
        return _load(self.builder)(config, meshcat, station_factory)

    def task_spec(self, config=None):
        config = self.default_config() if config is None else config
        self.check_config(config)
        config.validate()
        return _load(self.spec)(self.name, config)

    def make_oracle(self, task, gain: float = 1.0):
        return _load(self.oracle)(task, gain)


TASKS: Registry = Registry("task name")  # name -> TaskEntry


def register(entry: TaskEntry) -> TaskEntry:
    TASKS.check_free(entry.name)
    if entry.embodiment not in EMBODIMENTS:
        raise ValueError(
            f"TaskEntry.embodiment ({entry.name}): expected one of {EMBODIMENTS}, got {entry.embodiment!r}"
        )
    if entry.tier not in TIERS:
        raise ValueError(f"TaskEntry.tier ({entry.name}): expected one of {TIERS}, got {entry.tier!r}")
    if any(other.env_id == entry.env_id for other in TASKS.values()):
        raise ValueError(f"TaskEntry.env_id ({entry.name}): {entry.env_id!r} is already taken")
    if entry.goal is not None and (
        entry.goal.achieved not in GOAL_ACHIEVERS
        or len(entry.goal.context) != 2
        or not 0 <= entry.goal.context[0] <= entry.goal.context[1]
    ):
        raise ValueError(
            f"TaskEntry.goal ({entry.name}): expected achieved in {GOAL_ACHIEVERS} and context (start, stop) "
            f"with 0 <= start <= stop, got {entry.goal!r}"
        )
    for field_name in ("episodes", "ablation_episodes"):
        budgets = getattr(entry, field_name)
        if not isinstance(budgets, dict) or not all(_positive_int(n) for n in budgets.values()):
            raise ValueError(
                f"TaskEntry.{field_name} ({entry.name}): expected {{profile name: positive episodes}}, got {budgets!r}"
            )
    if not _positive_int(entry.demo_episodes):
        raise ValueError(
            f"TaskEntry.demo_episodes ({entry.name}): expected a positive integer, got {entry.demo_episodes!r}"
        )
    missing = [name for name in entry.fixed_fields if name not in entry.config_defaults]
    if missing:
        raise ValueError(f"TaskEntry.fixed_fields ({entry.name}): {missing} need a value in config_defaults")
    TASKS.add(entry.name, entry)
    register_gym_id(entry)
    return entry


def register_gym_id(entry: TaskEntry) -> None:
    """Register the task's gymnasium id (idempotent) with its default config's episode length. Only the entry
    point is recorded, so nothing Drake-related is imported until gymnasium.make; without gymnasium it does
    nothing."""
    try:
        import gymnasium
    except ModuleNotFoundError:
        return
    if entry.env_id not in gymnasium.registry:
        gymnasium.register(
            id=entry.env_id,
            entry_point="diagrams.envs.task_env:DvrkTaskEnv",
            kwargs={"task": entry.name},
            max_episode_steps=entry.max_episode_steps,
        )


def env_ids() -> dict:
    """Task name -> gymnasium id of every task registered now."""
    return {name: entry.env_id for name, entry in TASKS.items()}


def _positive_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def get_task(name: str) -> TaskEntry:
    return TASKS.lookup(name)


def as_task_entry(task: str | TaskEntry) -> TaskEntry:
    """The entry of `task`: a registered name is looked up, an entry already resolved is returned as it is."""
    return task if isinstance(task, TaskEntry) else get_task(task)


def task_adl_set(name: str, default: str = "ours") -> str:
    """The ADL set the task maps onto (TaskEntry.adl_set), else `default`."""
    return get_task(name).adl_set_or(default)


def task_names(tiers=TIERS) -> tuple:
    return TASKS.names(lambda entry: entry.tier in tiers)


def _load(reference: str):
    module, _, attribute = reference.partition(":")
    return getattr(import_module(module), attribute)


_CONFIG = "diagrams.tasks.config"
_SPEC = "diagrams.tasks.spec"
register(
    TaskEntry(
        "psm-reach",
        "dvrk/PsmReach-v0",
        "PSM reach",
        "psm",
        f"{_CONFIG}:PsmReachConfig",
        "diagrams.tasks.psm_reach:PsmReachTask",
        f"{_SPEC}:psm_reach_spec",
        "diagrams.tasks.psm_reach:PsmReachOracle",
        max_episode_steps=300,
        surrol_id="NeedleReach-v0",
        goal=GoalInterface("tip"),
    )
)
register(
    TaskEntry(
        "ecm-static",
        "dvrk/EcmStaticTrack-v0",
        "ECM static",
        "ecm",
        f"{_CONFIG}:EcmTrackConfig",
        "diagrams.tasks.ecm_track:EcmTrackTask",
        f"{_SPEC}:ecm_track_spec",
        "diagrams.tasks.ecm_track:EcmTrackOracle",
        max_episode_steps=150,
        surrol_id="StaticTrack-v0",
        config_defaults={"moving": False},
        fixed_fields=("moving",),
        vision=True,
        episodes={"paper": 200, "quick": 60},
    )
)
register(
    TaskEntry(
        "ecm-active",
        "dvrk/EcmActiveTrack-v0",
        "ECM active",
        "ecm",
        f"{_CONFIG}:EcmTrackConfig",
        "diagrams.tasks.ecm_track:EcmTrackTask",
        f"{_SPEC}:ecm_track_spec",
        "diagrams.tasks.ecm_track:EcmTrackOracle",
        max_episode_steps=800,
        surrol_id="ActiveTrack-v0",
        config_defaults={
            "moving": True,
            "max_episode_steps": 800,
            "success_threshold": 25.0,
            "terminate_on_success": False,
        },
        fixed_fields=("moving",),
        vision=True,
        # The paper's Table 2: 100 episodes; quick: the ablations' 10 is the metrics' 10-episode window, below
        # which no run can count as converged.
        episodes={"paper": 100, "quick": 20},
        ablation_episodes={"paper": 100, "quick": 10},
        demo_episodes=5,
    )
)
register(
    TaskEntry(
        "psm-reach-around",
        "dvrk/PsmReachAround-v0",
        "PSM reach around",
        "psm",
        "diagrams.tasks.psm_reach_around:PsmReachAroundConfig",
        "diagrams.tasks.psm_reach_around:PsmReachAroundTask",
        "diagrams.tasks.psm_reach_around:reach_around_spec",
        "diagrams.tasks.psm_reach_around:PsmReachAroundOracle",
        max_episode_steps=300,
        tier="extended",
        goal=GoalInterface("tip", context=(3, 8)),  # tip - the wall's top centre, the wall's half width
        adl_set="over-object",  # the activities with the ADL obstacle channel its Z maps the wall onto
    )
)
register(
    TaskEntry(
        "psm-gauze-retrieve",
        "dvrk/PsmGauzeRetrieve-v0",
        "PSM gauze retrieve",
        "psm",
        "diagrams.tasks.psm_gauze_retrieve:PsmGauzeRetrieveConfig",
        "diagrams.tasks.psm_gauze_retrieve:PsmGauzeRetrieveTask",
        "diagrams.tasks.psm_gauze_retrieve:gauze_retrieve_spec",
        "diagrams.tasks.psm_gauze_retrieve:PsmGauzeRetrieveOracle",
        max_episode_steps=300,
        surrol_id="GauzeRetrieve-v0",
        tier="extended",
        adl_set="pick-place",
        goal=GoalInterface("target", context=(6, 8)),  # the jaw's aperture, held
    )
)
register(
    TaskEntry(
        "psm-needle-pick",
        "dvrk/PsmNeedlePick-v0",
        "PSM needle pick",
        "psm",
        "diagrams.tasks.psm_needle_pick:PsmNeedlePickConfig",
        "diagrams.tasks.psm_needle_pick:PsmNeedlePickTask",
        "diagrams.tasks.psm_needle_pick:needle_pick_spec",
        "diagrams.tasks.psm_needle_pick:PsmNeedlePickOracle",
        max_episode_steps=300,
        surrol_id="NeedlePick-v0",
        tier="extended",
        adl_set="pick-place",
        goal=GoalInterface("target", context=(6, 9)),  # the needle's misalignment, the jaw's aperture, held
        wrist_rule="diagrams.tasks.psm_needle_pick:follower_wrist_rule",
    )
)
register(
    TaskEntry(
        "psm-peg-transfer",
        "dvrk/PsmPegTransfer-v0",
        "PSM peg transfer",
        "psm",
        "diagrams.tasks.psm_peg_transfer:PsmPegTransferConfig",
        "diagrams.tasks.psm_peg_transfer:PsmPegTransferTask",
        "diagrams.tasks.psm_peg_transfer:peg_transfer_spec",
        "diagrams.tasks.psm_peg_transfer:PsmPegTransferOracle",
        max_episode_steps=150,
        surrol_id="PegTransfer-v0",
        tier="extended",
        adl_set="pick-place",
        goal=GoalInterface("target", context=(6, 8)),  # the jaw's aperture, held
        # 150 steps: MBPO's 5000-step warm-up is 34 episodes, so 'quick' is ecm-static's 60; ablations (no MBPO) 15.
        episodes={"paper": 200, "quick": 60},
        ablation_episodes={"paper": 200, "quick": 15},
    )
)
# The ECM tasks of SurRoL's with 50-step episodes: MBPO's 5000-step random warm-up is 100 of them, so 'quick'
# gives 30 more to learn in and 'paper' twice Table 2's 200 (a sixth of psm-reach's steps per episode).
_SHORT_ECM_EPISODES = {"paper": 400, "quick": 130}
register(
    TaskEntry(
        "ecm-reach",
        "dvrk/EcmReach-v0",
        "ECM reach",
        "ecm",
        "diagrams.tasks.ecm_reach:EcmReachConfig",
        "diagrams.tasks.ecm_reach:EcmReachTask",
        "diagrams.tasks.ecm_reach:ecm_reach_spec",
        "diagrams.tasks.ecm_reach:EcmReachOracle",
        max_episode_steps=50,
        surrol_id="ECMReach-v0",
        z_space=False,  # neither pixel centroids nor tip - goal of a PSM: Z has no map for it
        tier="extended",
        episodes=dict(_SHORT_ECM_EPISODES),
        ablation_episodes={"paper": 400, "quick": 30},
    )
)
register(
    TaskEntry(
        "ecm-misorient",
        "dvrk/EcmMisorient-v0",
        "ECM misorient",
        "ecm",
        "diagrams.tasks.ecm_misorient:EcmMisorientConfig",
        "diagrams.tasks.ecm_misorient:EcmMisorientTask",
        "diagrams.tasks.ecm_misorient:ecm_misorient_spec",
        "diagrams.tasks.ecm_misorient:EcmMisorientOracle",
        max_episode_steps=50,
        surrol_id="MisOrient-v0",
        z_space=False,  # neither pixel centroids nor tip - goal of a PSM: Z has no map for it
        tier="extended",
        episodes=dict(_SHORT_ECM_EPISODES),
        ablation_episodes={"paper": 400, "quick": 30},
    )
)
register(
    TaskEntry(
        "psm-bi-peg-transfer",
        "dvrk/PsmBiPegTransfer-v0",
        "PSM bimanual peg transfer",
        "psm",
        "diagrams.tasks.psm_bi_peg_transfer:PsmBiPegTransferConfig",
        "diagrams.tasks.psm_bi_peg_transfer:PsmBiPegTransferTask",
        "diagrams.tasks.psm_bi_peg_transfer:bi_peg_transfer_spec",
        "diagrams.tasks.psm_bi_peg_transfer:PsmBiPegTransferOracle",
        max_episode_steps=150,
        surrol_id="BiPegTransfer-v0",
        tier="extended",
        # Two arms: Z (one tip - goal) and the goal-conditioned view (one tip, one object) have no map for it.
        z_space=False,
        # 150 steps as psm-peg-transfer, so its budgets: 'quick' leaves MBPO's 34-episode warm-up room to learn.
        episodes={"paper": 200, "quick": 60},
        ablation_episodes={"paper": 200, "quick": 15},
    )
)
register(
    TaskEntry(
        "psm-needle-regrasp",
        "dvrk/PsmNeedleRegrasp-v0",
        "PSM bimanual needle regrasp",
        "psm",
        "diagrams.tasks.psm_needle_regrasp:PsmNeedleRegraspConfig",
        "diagrams.tasks.psm_needle_regrasp:PsmNeedleRegraspTask",
        "diagrams.tasks.psm_needle_regrasp:needle_regrasp_spec",
        "diagrams.tasks.psm_needle_regrasp:PsmNeedleRegraspOracle",
        max_episode_steps=125,
        surrol_id="NeedleRegrasp-v0",
        tier="extended",
        # Two arms: Z (one tip - goal) and the goal-conditioned view (one tip, one object) have no map for it.
        z_space=False,
        # 125 steps: MBPO's 5000-step warm-up is 40 episodes, so psm-bi-peg-transfer's 'quick' 60 leaves it 20.
        episodes={"paper": 200, "quick": 60},
        ablation_episodes={"paper": 200, "quick": 15},
    )
)
