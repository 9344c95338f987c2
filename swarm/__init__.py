"""The ``swarm`` command: runs, benchmarks, experiments, recordings (:mod:`swarm.cli`)."""

#: what ``swarm`` says when Ctrl-C ends it, at any moment (swarm.__main__, swarm.cli)
INTERRUPTED_LINE = "swarm: interrupted; every process stopped"
