"""``sparsedff demo``: the whole method on a built-in simulated task, Bowl1 → Mug (paper Table 1).

1. render the source scene (bowl1 at the table centre, 4 views, default depth noise);
2. load the stored demo grasp of bowl1 (package data, made by ``sim demo``);
3. ``fit`` the feature field and φ on the source;
4. render a target scene (the mug at trial 0's placement of the ``bowl1_to_mug`` task of the
   ``paper-rigid`` suite);
5. ``transfer`` the demo to the target;
6. execute the result in simulation (``sim grasp``: approach, close, lift, hold), filmed;
7. write ``report.html`` (:mod:`sparsedff.viz.demo_report`): every stage's picture, the video,
   the timings and the commands that reproduce each stage.

Every stage is the same code as its command; the method reads the scene directories only, the
execution reads the target's ``gt.json``. Outputs (under ``out``): ``source/`` and ``target/``
(scene directories with ``gt.json``), ``demo.json``, ``model/``, ``result.json`` (the transferred
pose, with its optimisation recorded as ``transfer --record`` does), ``outcome.json`` (the
grasp's outcome), ``execution.mp4`` (unless the video goes elsewhere or is not made),
``report.html`` and ``summary.json`` (paths, success, timings, the device, the command line of each stage).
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

from sparsedff.errors import InputError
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

    film: bool = True
    """Film the execution (``out/execution.mp4`` unless ``run_demo``'s ``video`` says where) and
    show it in the report; ``False`` (``--no-video``) saves the rendering time."""

    _method = field_validator("method")(registered_method)

    @classmethod
    def quick(cls, trial: int = 0, method: str = DEFAULT_METHOD, hand: str = DEFAULT_HAND, film: bool = True) -> DemoSettings:
        """320 × 240 renders, 300 φ iterations, 8 restarts × 150 iterations (about 4× faster)."""
        return cls(width=320, height=240, fit_iterations=300, restarts=8, iterations=150, trial=trial, method=method,
                   hand=hand, film=film)


def _demo(obj: str, hand: Any, source: Path, stage: Callable[[str, Callable[[], Any]], Any]) -> tuple[Any, Path | None]:
    """The demo of ``obj`` for ``hand`` and the stored file it came from: its stored one, else
    one searched on the rendered ``source`` scene (timed as the stage ``search demo``; no file)."""
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import demo_path, stored_demo

    path = demo_path(obj, None, hand.name)
    if path.is_file():
        return stored_demo(obj, hand), path
    return stage("search demo", lambda: synthesize_demo(source, hand=hand)), None


def _commands(paths: dict[str, Path], settings: DemoSettings, requests: tuple[Any, Any],
              stored: Path | None) -> list[tuple[str, list[str]]]:
    """The (stage, command words) that reproduce the demo's stages into ``paths`` (the final ones)."""
    from sparsedff.viz.demo_report import scene_command

    def extra(*pairs: tuple[str, object]) -> list[str]:
        return [str(w) for flag, value in pairs if value is not None for w in (flag, value)]

    hand = extra(("--hand", settings.hand if settings.hand != DEFAULT_HAND else None))
    demo = (["cp", str(stored), str(paths["demo"])] if stored is not None else
            ["sparsedff", "sim", "demo", "--scene", str(paths["source"]), "--out", str(paths["demo"]), *hand])
    method = extra(("--method", settings.method if settings.method != DEFAULT_METHOD else None))
    return [
        ("render the source scene", scene_command(requests[0], paths["source"])),
        ("the demo grasp" + (" (the package's stored one)" if stored is not None else " (searched)"), demo),
        ("fit the field", ["sparsedff", "fit", "--scene", str(paths["source"]), "--demo", str(paths["demo"]), "--out",
                           str(paths["model"]), *method, *extra(("--iterations", settings.fit_iterations)), *hand]),
        ("render the target scene", scene_command(requests[1], paths["target"])),
        ("transfer the grasp", ["sparsedff", "transfer", "--model", str(paths["model"]), "--scene", str(paths["target"]),
                                "--out", str(paths["result"]), "--record",
                                *extra(("--restarts", settings.restarts), ("--iterations", settings.iterations))]),
        ("execute it in simulation" + (", filmed" if "video" in paths else ""),
         ["sparsedff", "sim", "grasp", "--scene", str(paths["target"]), "--pose", str(paths["result"]), "--out",
          str(paths["outcome"]), *extra(("--video", paths.get("video")))]),
        ("the pictures (and an interactive 3D page), beside the demo's directory",
         ["sparsedff", "viz", "transfer", "--result", str(paths["result"]), "--out",
          str(paths["result"].parent.with_name(f"{paths['result'].parent.name}-viz")), "--html"]),
    ]


def _output_names(settings: DemoSettings, video: Path | None) -> dict[str, str]:
    """The demo's outputs by key, as names under ``out`` (no ``video`` when it is not filmed)."""
    names = {"source": "source", "target": "target", "demo": "demo.json", "model": "model", "result": "result.json",
             "outcome": "outcome.json", "video": "execution.mp4", "report": "report.html", "summary": "summary.json"}
    if not settings.film:
        if video is not None:
            raise InputError("--video", "not with --no-video")
        del names["video"]
    return names


def run_demo(out: Path, settings: DemoSettings | None = None, log: Callable[[str], None] | None = None,
             video: Path | None = None, device: Any = "cpu") -> dict[str, Any]:
    """Run the demo into ``out`` and return the summary.

    ``out`` is written atomically: it may be missing, empty or an earlier demo's outputs
    (replaced when the new ones are complete); anything else is refused before the demo runs.
    The files record the final paths under ``out``. ``log`` gets one line per finished stage.
    The execution is filmed (:class:`~sparsedff.sim.video.VideoRecorder`) into ``video``
    (``.mp4`` or ``.gif``; default ``out/execution.mp4``) and shown in ``out/report.html``;
    ``device``: where the fit and the transfer run (:mod:`sparsedff.device`).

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
    from sparsedff.viz.demo_report import command_line

    settings = settings or DemoSettings()
    log = log or (lambda _m: None)
    out = Path(out)
    claim_directory(out, DEMO_OUTPUT)
    suite = load_suite(DEMO_SUITE)
    task = next(t for t in suite.tasks if t.name == DEMO_TASK)
    hand = load_hand(settings.hand)
    names = _output_names(settings, video)
    paths = {k: out / v for k, v in names.items()} | ({"video": Path(video)} if video is not None else {})
    timing: dict[str, float] = {}

    def stage(name: str, fn: Callable[[], Any]) -> Any:
        t = time.perf_counter()
        value = fn()
        timing[name] = time.perf_counter() - t
        log(f"{name}: {timing[name]:.1f} s")
        return value

    with atomic_directory(out, DEMO_OUTPUT) as tmp:
        work = {k: tmp / v for k, v in names.items()}  # where the files are written now
        film_to = Path(video) if video is not None else work.get("video")  # None: not filmed
        requests = (source_request(suite, task, settings.width, settings.height),
                    target_request(suite, task, settings.trial, settings.width, settings.height))
        stage("render source", lambda: render_scene(requests[0], work["source"]))
        demo, stored = _demo(task.demo.object, hand, work["source"], stage)
        demo.write(work["demo"])
        method = get_method(settings.method)
        config = method.fit_config().with_iterations(settings.fit_iterations)
        scenes = {"source": read_scene(work["source"])}  # read once, for the fit and the report
        model = stage("fit", lambda: fit(scenes["source"], demo, config, device=device))
        model = replace(model, info={**model.info, "scene": str(paths["source"]), "hand": hand.record()})
        save_model(model, work["model"])
        stage("render target", lambda: render_scene(requests[1], work["target"]))
        scenes["target"] = read_scene(work["target"])
        opt = method.optimize_config().model_copy(update={"record_terms": True} | {
            k: v for k, v in (("restarts", settings.restarts), ("iterations", settings.iterations)) if v is not None})
        result = stage("transfer", lambda: transfer(model, scenes["target"], hand, opt, device=device, inputs={
            "model": str(paths["model"]), "scene": str(paths["target"])}))
        result.pose.write(work["result"])
        outcome = stage("execute", lambda: execute_grasp(work["target"], result.pose, hand=hand, video=film_to))
        commands = _commands(paths, settings, requests, stored)
        outcome = outcome.model_copy(update={"inputs": {"scene": str(paths["target"]), "pose": str(paths["result"])}})
        outcome.write(work["outcome"])
        summary = {
            "format": DEMO_FORMAT, "task": f"{task.demo.object} → {task.target.object}", "success": outcome.success,
            "reason": outcome.reason, "lift_m": outcome.lift_m, "target": requests[1].model_dump(mode="json"),
            "energy": result.pose.energy, "timing_s": timing, "settings": settings.model_dump(mode="json"),
            "device": str(device), "paths": {k: str(v) for k, v in paths.items()},
            "commands": [{"stage": name, "command": command_line(words)} for name, words in commands],
        }
        stage("report", lambda: _report(summary, model, scenes, work, result, hand, film_to, commands))
        work["summary"].write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    return summary


def _report(summary: dict[str, Any], model: Any, scenes: dict[str, Any], work: dict[str, Path], result: Any, hand: Any,
            video: Path | None, commands: list[tuple[str, list[str]]]) -> None:
    """Write the demo's ``report.html`` into ``work["report"]`` (:mod:`sparsedff.viz.demo_report`);
    ``scenes``: the source and target scenes as read for the fit and the transfer."""
    from sparsedff.pipeline import cleaned_cloud
    from sparsedff.viz.demo_report import DemoRun, write_report

    source, target = scenes["source"], scenes["target"]
    run = DemoRun(summary, model, source, cleaned_cloud(source, model.config), result,
                  cleaned_cloud(target, model.config), hand, video, commands)
    write_report(run, work["report"])
