"""The gymnasium side of the project: the registered task env (`task_env.DvrkTaskEnv`), its
goal-conditioned view for hindsight replay (`goal`), and batched versions of it (`factory`: a vector env
of processes that each step several envs, `vector`, optionally as one Drake Diagram, `shared_diagram`, or
an EnvPool-style asynchronous pool, `pool`)."""

from diagrams.envs.factory import VECTORIZATION_MODES, make_env_pool, make_vector_env
from diagrams.envs.goal import GoalConditionedEnv, make_goal_env
from diagrams.envs.task_env import SOLVER_FAILURE, DvrkTaskEnv, Normalization

__all__ = [
    "SOLVER_FAILURE",
    "VECTORIZATION_MODES",
    "DvrkTaskEnv",
    "GoalConditionedEnv",
    "Normalization",
    "make_env_pool",
    "make_goal_env",
    "make_vector_env",
]
