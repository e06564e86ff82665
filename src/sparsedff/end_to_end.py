"""``sparsedff demo``: the whole method on a built-in simulated task, Bowl1 → Mug (paper Table 1).

1. render the source scene (bowl1 at the table centre, 4 views, default depth noise);
2. load the stored demo grasp of bowl1 (package data, made by ``sim demo``);
3. ``fit`` the feature field and φ on the source;
4. render a target scene (the mug at trial 0's placement of the ``bowl1_to_mug`` task of the
   ``paper-rigid`` suite);
5. ``transfer`` the demo to the target;
6. execute the result in simulation (``sim grasp``: approach, close, lift, hold).

Every stage is the same code as its command; the method reads the scene directories only, the
execution reads the target's ``gt.json``. Outputs (under ``out``): ``source/`` and ``target/``
(scene directories with ``gt.json``), ``demo.json``, ``model/``, ``result.json`` (the transferred
pose), ``outcome.json`` (the grasp's outcome) and ``summary.json`` (paths, success, timings).
``out`` is one atomic directory output (:data:`DEMO_OUTPUT`): everything is written into a
temporary sibling and renamed when complete, replacing only an earlier demo's outputs.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from sparsedff.hand.description import DEFAULT_HAND
from sparsedff.methods import DEFAULT_METHOD, get_method, registered_method
from sparsedff.outputs import OutputKind, claim_directory, format_is

#: The demo's task: a row of the built-in ``paper-rigid`` suite.
DEMO_SUITE, DEMO_TASK = "paper-rigid", "bowl1_to_mug"
DEMO_FORMAT = "sparsedff-demo/1"
"""The ``format`` of the demo's ``summary.json``."""
DEMO_OUTPUT = OutputKind("demo", "demo directory", "summary.json", format_is(DEMO_FORMAT))
"""``demo --out``: replaced only when it holds an earlier demo's outputs and nothing else."""


class DemoSettings(BaseModel):
    """The demo's settings; :meth:`quick` is the small CI version."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    width: int = Field(640, ge=16)
    height: int = Field(480, ge=16)
    fit_iterations: int | None = Field(None, ge=1)
    """φ training iterations (``None``: ``fit``'s default)."""
    restarts: int | None = Field(None, ge=1)
    iterations: int | None = Field(None, ge=0)
    """Optimiser restarts and iterations (``None``: ``transfer``'s defaults)."""
    trial: int = Field(0, ge=0)
    """Which trial's target placement of the task to use."""
    method: str = DEFAULT_METHOD
    """The named method (:data:`sparsedff.methods.METHODS`)."""
    hand: str = DEFAULT_HAND
    """The hand (``--hand``): a built-in name or a ``sparsedff-hand/1`` file. Its stored demo of
    the source is used where the package has one, else one is searched on the source scene."""

    _method = field_validator("method")(registered_method)

    @classmethod
    def quick(cls, trial: int = 0, method: str = DEFAULT_METHOD, hand: str = DEFAULT_HAND) -> DemoSettings:
        """320 × 240 renders, 300 φ iterations, 8 restarts × 150 iterations (about 4× faster)."""
        return cls(width=320, height=240, fit_iterations=300, restarts=8, iterations=150, trial=trial, method=method,
                   hand=hand)


def _demo(obj: str, hand: Any, source: Path, stage: Callable[[str, Callable[[], Any]], Any]) -> Any:
    """The demo of ``obj`` for ``hand``: its stored one, else one searched on the rendered
    ``source`` scene (timed as the stage ``search demo``)."""
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import demo_path, stored_demo

    if demo_path(obj, None, hand.name).is_file():
        return stored_demo(obj, hand)
    return stage("search demo", lambda: synthesize_demo(source, hand=hand))


def run_demo(out: Path, settings: DemoSettings | None = None, log: Callable[[str], None] | None = None,
             video: Path | None = None) -> dict[str, Any]:
    """Run the demo into ``out`` and return the summary.

    ``out`` is written atomically: it may be missing, empty or an earlier demo's outputs
    (replaced when the new ones are complete); anything else is refused before the demo runs.
    The files record the final paths under ``out``. ``log`` gets one line per finished stage.
    ``video`` (``.mp4`` or ``.gif``) films the execution (:class:`~sparsedff.sim.video.VideoRecorder`).

    Raises:
        InputError: ``out`` holds something else, or cannot be written.
    """
    from dataclasses import replace

    from sparsedff.atomic import atomic_directory
    from sparsedff.bench.suite import load_suite, source_request, target_request
    from sparsedff.hand.hands import load_hand
    from sparsedff.model import save_model
    from sparsedff.pipeline import fit
    from sparsedff.scene.io import read_scene
    from sparsedff.sim.grasp import execute_grasp
    from sparsedff.sim.tabletop import render_scene
    from sparsedff.grasp_transfer import transfer

    settings = settings or DemoSettings()
    log = log or (lambda _m: None)
    out = Path(out)
    claim_directory(out, DEMO_OUTPUT)
    suite = load_suite(DEMO_SUITE)
    task = next(t for t in suite.tasks if t.name == DEMO_TASK)
    hand = load_hand(settings.hand)
    names = {"source": "source", "target": "target", "demo": "demo.json", "model": "model", "result": "result.json",
             "outcome": "outcome.json", "summary": "summary.json"}
    paths = {k: out / v for k, v in names.items()}
    timing: dict[str, float] = {}

    def stage(name: str, fn: Callable[[], Any]) -> Any:
        t = time.perf_counter()
        value = fn()
        timing[name] = time.perf_counter() - t
        log(f"{name}: {timing[name]:.1f} s")
        return value

    with atomic_directory(out, DEMO_OUTPUT) as tmp:
        work = {k: tmp / v for k, v in names.items()}  # where the files are written now
        stage("render source", lambda: render_scene(source_request(suite, task, settings.width, settings.height), work["source"]))
        demo = _demo(task.demo.object, hand, work["source"], stage)
        demo.write(work["demo"])
        method = get_method(settings.method)
        config = method.fit_config().with_iterations(settings.fit_iterations)
        model = stage("fit", lambda: fit(read_scene(work["source"]), demo, config))
        model = replace(model, info={**model.info, "scene": str(paths["source"]), "hand": hand.record()})
        save_model(model, work["model"])
        target_req = target_request(suite, task, settings.trial, settings.width, settings.height)
        stage("render target", lambda: render_scene(target_req, work["target"]))
        opt = method.optimize_config().model_copy(update={k: v for k, v in (("restarts", settings.restarts), ("iterations", settings.iterations)) if v is not None})
        result = stage("transfer", lambda: transfer(model, read_scene(work["target"]), hand, opt,
                                                    inputs={"model": str(paths["model"]), "scene": str(paths["target"])}))
        result.pose.write(work["result"])
        outcome = stage("execute", lambda: execute_grasp(work["target"], result.pose, hand=hand, video=video))
        outcome = outcome.model_copy(update={"inputs": {"scene": str(paths["target"]), "pose": str(paths["result"])}})
        outcome.write(work["outcome"])
        summary = {
            "format": DEMO_FORMAT,
            "task": f"{task.demo.object} → {task.target.object}",
            "success": outcome.success,
            "reason": outcome.reason,
            "lift_m": outcome.lift_m,
            "target": target_req.model_dump(mode="json"),
            "energy": result.pose.energy,
            "timing_s": timing,
            "settings": settings.model_dump(mode="json"),
            "paths": {k: str(v) for k, v in paths.items()} | ({"video": str(video)} if video is not None else {}),
        }
        work["summary"].write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return summary
