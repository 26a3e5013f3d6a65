"""Learners and the runs they make: the method registry (`methods`), online episodes of an agent on a task env
with their records (`runner`), stable-baselines3's SAC with or without hindsight replay and its resumable
state (`sb3_runner`), the prior buffer that gives it half of every batch (`prior_buffer`), human motion
executed on the robot as a method and as a prior (`adl_replay`), the grasp tasks' exploration aid
(`grasped_starts`), and the tasks' scripted oracles run on their envs (`oracles`)."""
