"""diagrams.registry.Registry: the one registry shape of tasks, methods and real-world protocols."""

import pytest

from diagrams.learners.methods import METHODS
from diagrams.real.protocols import PROTOCOLS
from diagrams.registry import Registry
from diagrams.tasks.registry import TASKS


def test_a_registry_keeps_order_refuses_a_second_name_and_names_the_known_ones():
    registry = Registry("widget")
    registry.add("b", 2)
    registry.add("a", 1)
    assert registry.names() == ("b", "a") and registry.names(lambda entry: entry > 1) == ("b",)
    with pytest.raises(ValueError, match="widget 'a' is registered twice"):
        registry.add("a", 3)
    assert registry.lookup("a") == 1
    with pytest.raises(ValueError, match=r"widget: expected one of \('b', 'a'\), got 'c'"):
        registry.lookup("c")


def test_tasks_methods_and_protocols_share_it():
    assert all(isinstance(registry, Registry) for registry in (TASKS, METHODS, PROTOCOLS))
    assert {"psm-reach", "sf-gpi", "psm-reach-grasp"} <= set(TASKS) | set(METHODS) | set(PROTOCOLS)
