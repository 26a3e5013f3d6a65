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


def start_recording(env) -> None:
    env.task.station.visualizer.StartRecording(set_transforms_while_recording=False)


def finish_recording(env, meshcat, path):
    """Stop the recording started with `start_recording`, publish it, and write the page atomically."""
    from dvrk_drake.meshcat_tools import write_text_atomically

    visualizer = env.task.station.visualizer
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return write_text_atomically(path, meshcat.StaticHtml())
