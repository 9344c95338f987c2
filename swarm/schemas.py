"""The JSON schema of every file swarm writes, from the msgspec types it writes them with.

Each file's top-level type carries its schema's name and version in its ``schema`` field
(``swarm.summary/1``, ``swarm.bandwidth/1``, ...), and the same types validate a file when
read back (``msgspec.json.decode(data, type=...)``): one definition validates, documents
and exports it (``swarm schema NAME``).
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import msgspec

__all__ = ["FILES", "ReportError", "checked_row", "file_type", "schema_of", "write_report"]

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


class ReportError(RuntimeError):
    """A result its file's type does not fit: a bug in swarm, the result kept beside."""


def write_report(path: Path, doc: Mapping[str, Any], report_type: type[R]) -> R:
    """Write the result ``doc`` to ``path`` as JSON of type ``report_type``.

    Parameters
    ----------
    path : Path
        The file to write (``bandwidth.json``, ...).
    doc : mapping
        The result, as the command built it.
    report_type : msgspec.Struct subclass
        The file's tagged type; the file's first key is its tag, under ``schema``.

    Returns
    -------
    report_type
        The result as written.

    Raises
    ------
    ReportError
        If the type refuses a value (out of its bounds, of another type) or lacks a key of
        ``doc`` at any depth, which the file would then drop. The result is written as it
        is to ``<name>.rejected.json`` first, so that a long benchmark's numbers are not
        lost to a bug in its type.
    """
    report, why = _fit(doc, report_type, "the result")
    if report is not None:
        path.write_bytes(msgspec.json.format(msgspec.json.encode(report), indent=2) + b"\n")
        return report
    kept = path.with_name(f"{path.stem}.rejected.json")
    kept.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    raise ReportError(f"{path.name}: {why}; the result is in {kept}")


def checked_row(row: dict[str, Any], row_type: type[msgspec.Struct], run: str) -> dict[str, Any]:
    """``row``, once its file's row type holds it: checked as each run ends, so that a
    bug in the type stops a long benchmark after its first run, not at its file.

    Raises
    ------
    ReportError
        Naming ``run`` (where that run's summary.json is) and what does not fit.
    """
    typed, why = _fit(row, row_type, "its row")
    if typed is None:
        raise ReportError(f"{run}: {why}")
    return row


def _fit(doc: Mapping[str, Any], t: type[R], what: str) -> tuple[R, None] | tuple[None, str]:
    """``doc`` (called ``what`` in the reason) as type ``t``, or why it does not fit: a
    value ``t`` refuses, or a key of ``doc`` it lacks at any depth (``msgspec.convert``
    would drop it silently)."""
    try:
        typed = msgspec.convert(doc, t)
    except msgspec.ValidationError as exc:
        return None, f"{what} does not fit {t.__name__}: {exc}"
    written = msgspec.to_builtins(typed)
    written.pop("schema", None)
    where = _first_difference(msgspec.to_builtins(doc), written)
    return (typed, None) if where is None else (None, f"{t.__name__} does not hold {where}")


def _first_difference(want: Any, got: Any, where: str = "$") -> str | None:
    """The path of the first value ``got`` lacks or holds otherwise than ``want``."""
    if isinstance(want, dict) and isinstance(got, dict):
        for key, value in want.items():
            if key not in got:
                return f"{where}.{key}"
            found = _first_difference(value, got[key], f"{where}.{key}")
            if found is not None:
                return found
        return None
    if isinstance(want, list) and isinstance(got, list) and len(want) == len(got):
        for i, (w, g) in enumerate(zip(want, got, strict=True)):
            found = _first_difference(w, g, f"{where}[{i}]")
            if found is not None:
                return found
        return None
    return None if want == got else where
