"""What the command modules share: the console, the output checks, list options, the progress
bar, the hand and the closing."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from sparsedff.errors import InputError
from sparsedff.methods import METHODS
from sparsedff.overrides import parse_overrides
from sparsedff.validation import option_error

METHOD_NAMES = tuple(METHODS)

_out = Console(highlight=False, soft_wrap=True)

#: The energy-weight options of ``transfer`` and ``bench run`` (one help text each; ``None``: the
#: default of :class:`~sparsedff.hand.energy.EnergyWeights`).
SurfaceDistanceWeight = Annotated[
    float | None, typer.Option(help="λdist of the surface-distance term, per metre (0 = the paper's energy).")
]
JointPriorWeight = Annotated[float | None, typer.Option(help="λprior of the joint-prior term, per radian (0 = off).")]
InsideWeight = Annotated[
    float | None,
    typer.Option(help="λin of the inside term, per metre: the hand's cores below the target surface, seen through the "
                 "cloud's normals (0 = off).")
]
ContactWeight = Annotated[
    float | None,
    typer.Option(help="Weight of the demo's contact points in the surface-distance term (1 = every point alike)."),
]
#: How successive halving ranks the restarts (``None``: :class:`~sparsedff.hand.optimize.OptimizeConfig`'s default).
HalveBy = Annotated[
    str | None,
    typer.Option(help="What successive halving ranks the restarts by: estimate (the iteration's energy, the "
                 "default) or exact (the final choice's energy, every object point)."),
]


def _file_out(*paths: Path | None) -> None:
    """Refuse file outputs that cannot be written before any work is done."""
    from sparsedff.outputs import claim_file

    for path in paths:
        if path is not None:
            claim_file(path)


def _say(quiet: bool, message: str) -> None:
    if not quiet:
        _out.print(message)


VideoOption = Annotated[
    Path | None,
    typer.Option("--video", help="Film the execution into this .mp4 (or .gif): every phase, the outcome on the last frames."),
]


def _video_out(path: Path | None) -> Path | None:
    """``--video``'s path, checked (suffix, not a directory, writable) before any work is done."""
    if path is None:
        return None
    from sparsedff.sim.video import check_video_path

    checked = check_video_path(path)
    _file_out(checked)
    return checked


DeviceOption = Annotated[
    str,
    typer.Option("--device", help="Where the network backbone, φ, the fields and the optimiser run: auto (CUDA if "
                                  "torch sees a GPU, else the CPU), cpu, cuda or cuda:N."),
]


def _device(spec: str):
    """The :class:`torch.device` of ``--device`` (:func:`sparsedff.device.resolve_device`: a
    misspelt or absent device is one error line)."""
    from sparsedff.device import resolve_device

    return resolve_device(spec)


HandOption = Annotated[
    str | None,
    typer.Option("--hand", help="The hand: a built-in name (shadow, inspire, panda-gripper) or a sparsedff-hand/1 "
                                "YAML file (default: shadow)."),
]


def _hand(spec: str | None, recorded: dict | None = None):
    """The hand of ``--hand``, else the one a model's info (or a run) ``recorded``, else the default."""
    from sparsedff.hand.hands import recorded_hand

    return recorded_hand(recorded or {}, spec)


def _closing_config(off: bool, overrides: list[str] | None):
    """The :class:`~sparsedff.hand.closing.ClosingConfig` of ``--no-closing`` and ``--closing KEY=VALUE``."""
    from pydantic import ValidationError

    from sparsedff.hand.closing import ClosingConfig

    fields = parse_overrides(overrides or [], "--closing")
    if off:
        fields["enabled"] = False
    try:
        return ClosingConfig(**fields)
    except ValidationError as exc:
        raise option_error(exc, override="--closing") from None


def _csv(value: str | None, option: str, kind: type = str) -> list | None:
    """``"a,b"`` → ``["a", "b"]`` (converted by ``kind``); ``None`` stays ``None``."""
    if value is None:
        return None
    items = [v.strip() for v in value.split(",") if v.strip()]
    try:
        return [kind(v) for v in items]
    except ValueError:
        raise InputError(option, f"expected a comma-separated list of {kind.__name__}, got {value!r}") from None


class _progress:
    """A rich progress bar on a TTY (unless quiet); yields an ``advance(step, loss)`` callback."""

    def __init__(self, quiet: bool, label: str, total: int) -> None:
        self._enabled = not quiet and total > 0 and sys.stderr.isatty()
        self._label, self._total = label, total

    def __enter__(self):
        if not self._enabled:
            return None
        from rich.progress import Progress

        self._bar = Progress(console=Console(stderr=True), transient=True)
        self._bar.__enter__()
        task = self._bar.add_task(self._label, total=self._total)

        def advance(step: int, loss: float) -> None:
            self._bar.update(task, completed=step, description=f"{self._label} (loss {loss:.3f})")

        return advance

    def __exit__(self, *exc: object) -> None:
        if self._enabled:
            self._bar.__exit__(*exc)
