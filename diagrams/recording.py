"""Finish a Meshcat recording of a task environment and write it as a self-contained HTML page."""
from __future__ import annotations


def start_recording(env) -> None:
    env.task.station.visualizer.StartRecording(set_transforms_while_recording=False)


def finish_recording(env, meshcat, path):
    """Stop the recording started with `start_recording`, publish it, and write the page atomically."""
    from dvrk_drake.meshcat_tools import write_text_atomically

    visualizer = env.task.station.visualizer
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return write_text_atomically(path, meshcat.StaticHtml())
