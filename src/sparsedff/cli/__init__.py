"""The ``sparsedff`` command line (DESIGN §3.1).

Exit codes: 0 done; 2 bad input or usage, or a fault of the machine (a full disk, a read-only
file system, a permission: :data:`sparsedff.errors.ENVIRONMENT_ERRNOS`), with one line
``sparsedff: error: <what>`` on stderr; 1 an internal error (set ``SPARSEDFF_DEBUG=1`` for the
traceback); 130 / 143 interrupted by SIGINT / SIGTERM, with one line ``sparsedff: error: interrupted`` / ``terminated``. Commands
that fail or are interrupted leave no partial output behind: both signals unwind the command
(:mod:`sparsedff.interrupt`), so the temporary outputs are removed and the previous ones stay.

The commands live in one module per group: :mod:`~sparsedff.cli.pipeline` (``demo``, ``fit``,
``corr``, ``transfer``), :mod:`~sparsedff.cli.view` (``view``), :mod:`~sparsedff.cli.sim`,
:mod:`~sparsedff.cli.scene`, :mod:`~sparsedff.cli.bench` and :mod:`~sparsedff.cli.viz`; what they share is in
:mod:`~sparsedff.cli._common`. Heavy modules (torch, mujoco) are imported inside the commands,
so that ``import sparsedff.cli`` stays light.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback

import typer
from typer.exceptions import TyperException

from sparsedff.cli.bench import bench_app
from sparsedff.cli.pipeline import corr_command, demo_command, fit_command, transfer_command
from sparsedff.cli.scene import scene_app
from sparsedff.cli.sim import sim_app
from sparsedff.cli.view import view_command
from sparsedff.cli.viz import viz_app
from sparsedff.errors import InputError, environment_fault
from sparsedff.interrupt import Interrupted, raise_interrupted, signal_actions

app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    help="SparseDFF: sparse-view distilled feature fields for one-shot dexterous grasp transfer.",
)
# the commands first, then the groups: the order of ``sparsedff --help``
app.command("demo")(demo_command)
app.command("fit")(fit_command)
app.command("corr")(corr_command)
app.command("transfer")(transfer_command)
app.command("view")(view_command)
app.add_typer(sim_app, name="sim")
app.add_typer(scene_app, name="scene")
app.add_typer(bench_app, name="bench")
app.add_typer(viz_app, name="viz")


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns (and, as a console script, exits with) the exit code."""
    try:
        with signal_actions({signal.SIGINT: raise_interrupted, signal.SIGTERM: raise_interrupted}):
            result = app(args=argv, prog_name="sparsedff", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        print("sparsedff: error: interrupted", file=sys.stderr)
        return 130
    except Interrupted as exc:
        print(f"sparsedff: error: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except TyperException as exc:  # usage errors: unknown command, missing or bad option
        message = exc.format_message().strip()
        if message:  # (no message: the help was shown for a bare group)
            print(f"sparsedff: error: {message.splitlines()[0]}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))
    except InputError as exc:
        print(f"sparsedff: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # an internal error: one line, traceback only on request
        if (fault := environment_fault(exc)) is not None:  # a full disk, a permission: not our bug
            print(f"sparsedff: error: {fault}", file=sys.stderr)
            return 2
        if os.environ.get("SPARSEDFF_DEBUG"):
            traceback.print_exc()
        print(f"sparsedff: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return result if isinstance(result, int) else 0


def run() -> None:
    """Console-script entry point."""
    sys.exit(main())
