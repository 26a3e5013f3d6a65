"""compare's scheduling: every online learner sorts as long, and the remaining-time estimate."""

from diagrams.experiments.compare import RemainingTime
from diagrams.learners.methods import METHODS


def test_every_learner_that_trains_at_each_step_is_marked_long():
    learners = [m for m in METHODS.values() if m.runner is not None or m.name.startswith("mbpo")]
    assert learners and all(m.online_learner for m in learners)
    assert not METHODS["greedy-z"].online_learner and not METHODS["adl-replay"].online_learner


def test_the_estimate_charges_each_job_left_the_mean_of_its_kind_shared_among_the_workers():
    jobs = [{"kwargs": {"method": m, "task": "t"}} for m in ("a", "a", "a", "b", "b")]
    estimate = RemainingTime(jobs, workers=2)
    assert estimate.finished("a", "t", 120.0) == "4 jobs left, about 4 min (estimated from finished jobs)"
    # b has no finished job yet: it is charged the mean of all finished ones, then its own
    assert estimate.finished("b", "t", 600.0).startswith("3 jobs left, about 7 min")
    for method in ("a", "a", "b"):
        last = estimate.finished(method, "t", 60.0)
    assert last == "none left"
    pretraining = RemainingTime([{"kwargs": {"task": "t"}}], workers=1)  # a pretraining job has no method
    assert pretraining.finished("pretrain", "t", 30.0) == "none left"
