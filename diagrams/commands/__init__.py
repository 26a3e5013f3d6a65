"""Sub-commands of `dvrk-sf`; see `diagrams.cli`."""
