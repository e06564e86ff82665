"""What every executed pose records besides its verdict: the object, the timings, the settings,
the software and the inputs (the shared part of the lift test's and the touch test's
``OUTCOME.json``, :class:`~sparsedff.sim.grasp.GraspOutcome` and
:class:`~sparsedff.sim.touch.TouchOutcome`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Self

from pydantic import BaseModel, ConfigDict, Field, SerializerFunctionWrapHandler, model_serializer

from sparsedff.atomic import write_json


class ExecutionRecord(BaseModel):
    """The provenance of one execution in simulation; subclasses add the verdict."""

    model_config = ConfigDict(frozen=True)

    object: str
    """The scene object's name."""
    timing_s: dict[str, float]
    """``build`` (scene and hand compiled) and ``simulate`` (the trial) wall seconds."""
    config: dict[str, Any]
    """The protocol (``grasp`` or ``touch``) and, for the lift test, the physics (``physics``)
    that produced the outcome."""
    software: dict[str, str]
    """Versions of sparsedff and MuJoCo."""
    warnings: list[str] = Field(default_factory=list)
    """What validating the pose changed (clamped joints) or noticed (couplings)."""
    inputs: dict[str, str] = Field(default_factory=dict)
    """The scene directory and pose file, where known."""

    @model_serializer(mode="wrap")
    def _verdict_first(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        """The subclass's fields (format, verdict, measurements) first, the provenance last."""
        data = handler(self)
        last = [k for k in ExecutionRecord.model_fields if k in data]
        return {**{k: v for k, v in data.items() if k not in last}, **{k: data[k] for k in last}}

    def with_inputs(self, scene: str | Path | dict[str, Any], source: str | Path | None,
                    out: str | Path | None = None) -> Self:
        """This record with its ``inputs`` (the scene directory unless ``scene`` is parsed content,
        the pose file ``source`` where known), written to ``out`` if given."""
        inputs = {} if isinstance(scene, dict) else {"scene": str(scene)}
        if source is not None:
            inputs["pose"] = str(source)
        recorded = self.model_copy(update={"inputs": inputs})
        if out is not None:
            recorded.write(out)
        return recorded

    def write(self, path: str | Path) -> None:
        """Write the outcome JSON atomically (a temporary sibling, then a rename)."""
        write_json(Path(path), self.model_dump(mode="json"))
