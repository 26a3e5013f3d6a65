"""A multibody step that SAP fails to converge on from a state at rest (to within rounding) is taken after a
nudge of the plant's velocities no measurement can see (dvrk_drake.plant.advance_past_sap_stalls)."""

from diagrams.deployment import SimulatedEpisodes
from diagrams.pipeline import make_env
from dvrk_drake import plant as plant_module
from sf_policy.adl import Representation
from sf_policy.agents import GreedyZAgent
from sf_policy.gpi import GPIConfig

# greedy-z on psm-gauze-retrieve, seed 0, multibody: the arm comes to rest by the goal and SAP fails to
# converge on the step from t = 2.63 s (step 27; found while measuring the multibody gate's solver failures).
STALLED_STEP = 27


def greedy_steps(env, steps: int):
    spec = env.unwrapped.task_spec
    agent = GreedyZAgent(Representation.robot_side(spec), spec, GPIConfig(candidates=64), seed=0)
    observation, _ = env.reset(seed=0)
    agent.reset(seed=0)
    infos = []
    for _ in range(steps):
        observation, _, terminated, truncated, info = env.step(agent.act(observation))
        infos.append(info)
        if terminated or truncated:
            break
    return infos


def test_a_step_sap_stalls_on_at_rest_is_taken_after_a_nudge(monkeypatch):
    env = make_env("psm-gauze-retrieve", mode="multibody")
    infos = greedy_steps(env, STALLED_STEP + 5)
    assert len(infos) == STALLED_STEP + 5 and not any("solver_failure" in info for info in infos)
    assert env.unwrapped.task.solver_nudges >= 1
    # Without the nudge the same episode ends at that step, by the solver.
    monkeypatch.setattr(plant_module, "SAP_NUDGES", ())
    infos = greedy_steps(env, STALLED_STEP + 5)
    assert len(infos) == STALLED_STEP and "failed to converge" in infos[-1]["solver_failure"]
    env.close()


def test_a_nudge_is_below_anything_a_measurement_resolves():
    assert max(plant_module.SAP_NUDGES) <= 1e-5  # rad/s or m/s: 1e-7 rad or m over a 10 ms plant step
    assert list(plant_module.SAP_NUDGES) == sorted(plant_module.SAP_NUDGES) and plant_module.SAP_NUDGES[0] == 1e-12


def test_a_deployed_episode_goes_on_past_the_stall_as_the_env_does(monkeypatch):
    """The same greedy-z episode run inside the diagram (one PolicyDeployment, the agent in its LeafSystem)
    takes the stalled step after a nudge and ends as the env's episode does; without nudges it ends there."""
    env = make_env("psm-gauze-retrieve", mode="multibody")
    looped = greedy_steps(env, 10_000)
    spec = env.unwrapped.task_spec
    agent = GreedyZAgent(Representation.robot_side(spec), spec, GPIConfig(candidates=64), seed=0)
    episodes = SimulatedEpisodes(env.unwrapped.task, agent)
    deployed = episodes.run(0)
    assert not deployed.solver_failure and deployed.steps == len(looped) > STALLED_STEP
    assert env.unwrapped.task.solver_nudges >= 1
    monkeypatch.setattr(plant_module, "SAP_NUDGES", ())
    stalled = episodes.run(0)
    assert stalled.solver_failure and stalled.steps == STALLED_STEP - 1
    env.close()
