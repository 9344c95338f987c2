"""The robot: its pure per-frame core (:class:`agents.brain.Brain`) and the asyncio shell
around it; the core runs compiled when a fresh build exists (:mod:`agents.accel`)."""

from agents.accel import activate

activate(__path__)
