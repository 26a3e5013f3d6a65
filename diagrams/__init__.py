"""Composition and running: task Diagrams, gymnasium environments, experiments and the `dvrk-sf` CLI."""

from diagrams.task_registry import TASKS

# Gymnasium ids of the simulated tasks (diagrams.envs.task_env.DvrkTaskEnv), from diagrams.task_registry;
# registered on `import diagrams` with their default configs' episode lengths.
ENV_IDS = {name: entry.env_id for name, entry in TASKS.items()}
MAX_EPISODE_STEPS = {name: entry.max_episode_steps for name, entry in TASKS.items()}


def register_envs() -> None:
    """Register the environment ids with gymnasium (idempotent). Only entry points are recorded, so
    nothing Drake-related is imported until gymnasium.make; without gymnasium this does nothing."""
    try:
        import gymnasium
    except ModuleNotFoundError:
        return
    for task, env_id in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id,
                entry_point="diagrams.envs.task_env:DvrkTaskEnv",
                kwargs={"task": task},
                max_episode_steps=MAX_EPISODE_STEPS[task],
            )


register_envs()
