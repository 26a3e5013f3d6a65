"""Composition and running: task Diagrams, gymnasium environments, experiments and the `dvrk-sf` CLI."""

# Gymnasium ids of the simulated tasks (diagrams.envs.DvrkTaskEnv); registered on `import diagrams`.
ENV_IDS = {"psm-reach": "dvrk/PsmReach-v0", "ecm-static": "dvrk/EcmStaticTrack-v0",
           "ecm-active": "dvrk/EcmActiveTrack-v0"}
# Their default configs' episode lengths, for gym.make's TimeLimit and spec (kept here because reading the
# configs imports Drake; tests/test_envs_ecosystem.py checks them against default_config).
MAX_EPISODE_STEPS = {"psm-reach": 300, "ecm-static": 150, "ecm-active": 800}


def register_envs() -> None:
    """Register the environment ids with gymnasium (idempotent). Only entry points are recorded, so
    nothing Drake-related is imported until gymnasium.make; without gymnasium this does nothing."""
    try:
        import gymnasium
    except ModuleNotFoundError:
        return
    for task, env_id in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="diagrams.envs:DvrkTaskEnv", kwargs={"task": task},
                               max_episode_steps=MAX_EPISODE_STEPS.get(task))


register_envs()
