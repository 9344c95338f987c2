"""The JSON schema of every file swarm writes, from the msgspec types it writes them with.

Each file's top-level type carries its schema's name and version in its ``schema`` field
(``swarm.summary/1``, ``swarm.bandwidth/1``, ...), and the same types validate a file when
read back (``msgspec.json.decode(data, type=...)``): one definition validates, documents
and exports it (``swarm schema NAME``).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import msgspec

__all__ = ["FILES", "file_type", "schema_of", "write_report"]

R = TypeVar("R", bound=msgspec.Struct)


class _File(NamedTuple):
    """Where a file's top-level type lives, and which command writes the file."""

    module: str
    type: str
    written_by: str
    #: whether the file names its schema in a ``schema`` field (a scenario, written by
    #: people, does not)
    tagged: bool = True


#: name -> the file's type; the names are those ``swarm schema`` takes
FILES: dict[str, _File] = {
    "summary": _File("swarm.summary", "Summary", "swarm run, swarm replay: summary.json"),
    "step": _File("swarm.step_bench", "StepReport", "swarm bench step: step.json"),
    "sim": _File("swarm.bench", "SimBenchReport", "swarm bench sim: sim.json"),
    "bandwidth": _File(
        "swarm.bandwidth", "BandwidthReport", "swarm bench bandwidth: bandwidth.json"
    ),
    "transport": _File(
        "protocol.transport_bench", "TransportReport", "swarm bench transport: transport.json"
    ),
    "latency": _File("swarm.latency", "LatencyReport", "swarm bench latency: latency.json"),
    "trigger": _File("swarm.trigger_bench", "TriggerReport", "swarm bench trigger: trigger.json"),
    "ablation": _File("swarm.ablation", "AblationReport", "swarm bench ablation: ablation.json"),
    "loss": _File("swarm.loss", "LossReport", "swarm bench loss: loss.json"),
    "chaos": _File("swarm.chaos", "ChaosReport", "swarm bench chaos: chaos.json"),
    "scenario": _File(
        "protocol.scenario",
        "Scenario",
        "yours (a TOML file, `swarm run FILE`); swarm run: scenario.json",
        tagged=False,
    ),
}


def file_type(name: str) -> type[msgspec.Struct]:
    """The msgspec type file ``name`` (a key of :data:`FILES`) is written with."""
    f = FILES[name]
    t = getattr(importlib.import_module(f.module), f.type)
    assert isinstance(t, type) and issubclass(t, msgspec.Struct)
    return t


def schema_of(name: str) -> dict[str, Any]:
    """The JSON schema of file ``name``, with every field's bounds and description."""
    return msgspec.json.schema(file_type(name))


def write_report(path: Path, doc: Mapping[str, Any], report_type: type[R]) -> R:
    """Write the result ``doc`` to ``path`` as JSON of type ``report_type``, and return it.

    The type checks every value on the way (``msgspec.convert``: a value out of its bounds
    raises ``msgspec.ValidationError``), and the file must say what ``doc`` says: a key the
    type does not have, at any depth, would be dropped, so it raises ``ValueError`` instead
    (a writer that gained a field its type lacks). The file's first key is the type's tag,
    under ``schema``.
    """
    report = msgspec.convert(doc, report_type)
    written = msgspec.to_builtins(report)
    written.pop("schema", None)
    if written != msgspec.to_builtins(doc):
        raise ValueError(
            f"{path.name}: {report_type.__name__} does not hold every key of the result"
        )
    path.write_bytes(msgspec.json.format(msgspec.json.encode(report), indent=2) + b"\n")
    return report
