"""Sub-commands of `dvrk-sf`; see `diagrams.cli`. One module a command, and `recording`: the Meshcat viewer
and page recordings of the commands' `--meshcat` / `--record` options."""
