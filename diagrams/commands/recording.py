"""Meshcat for task environments: a viewer for a command's `--meshcat`/`--record`, and recordings
written as self-contained HTML pages."""

from __future__ import annotations


def viewer_for(live: bool, record: bool, port: int | None = None):
    """A localhost Meshcat aimed at the workspace when the scene is watched live or recorded, else None."""
    if not (live or record):
        return None
    from dvrk_drake.meshcat_tools import DEFAULT_CAMERA, start_meshcat

    meshcat = start_meshcat(port)
    meshcat.SetCameraPose(*DEFAULT_CAMERA)
    if live:
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    return meshcat


def _visualizer(env_or_task):
    """The station's MeshcatVisualizer of a task, or of an env's task."""
    return getattr(env_or_task, "task", env_or_task).station.visualizer


def start_recording(env_or_task) -> None:
    _visualizer(env_or_task).StartRecording(set_transforms_while_recording=False)


def finish_recording(env_or_task, meshcat, path):
    """Stop the recording started with `start_recording`, publish it, and write the page atomically."""
    from dvrk_drake.meshcat_tools import write_text_atomically

    visualizer = _visualizer(env_or_task)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return write_text_atomically(path, meshcat.StaticHtml())
