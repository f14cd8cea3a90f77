"""The ``cosim`` command line.

Each sub-command lives in its own module and registers itself on :data:`app`. :func:`main` is the
only place that decides how the process ends (the table is :mod:`cosim.outcomes`'):

* bad input -- a usage error of the command line (unknown command or option, missing argument, a value
  of the wrong type) or an :class:`cosim.errors.InputError` raised while checking the input -- prints
  one unwrapped line ``error: ...`` on stderr and exits 2, before anything runs;
* ``cosim --version`` prints the version and exits 0; ``cosim`` alone prints the help and exits 0;
* Ctrl-C anywhere (certificate, flight, sweep) prints ``interrupted; ...`` with what was kept and where,
  and exits 130;
* any other exception is a bug: one line ``internal error: <Type>: <message> (a bug in cosim; full
  traceback in <file>)``, the traceback written to a temporary file, exit 1;
* otherwise the command's own code (``cosim run`` exits with the run's outcome, :mod:`cosim.cli.run`).

typer vendors its own copy of click in recent versions (``typer._click``; older ones use ``click``):
the exceptions of both are caught, by class, so that neither leaks a traceback.
"""

from __future__ import annotations

import importlib
import sys
import tempfile
import traceback
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.console import Console

from cosim import __version__, interrupts
from cosim.errors import FlightSetupError, InputError
from cosim.outcomes import EXIT_BAD_INPUT, EXIT_INTERNAL_ERROR, EXIT_INTERRUPTED, EXIT_OK

app = typer.Typer(
    name="cosim",
    help="Delayed consensus formation control: certify gains, fly them in JSBSim, compare with the ideal model.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
#: Messages on stderr are never wrapped (a message is one line, whatever the terminal's width).
err_console = Console(stderr=True, soft_wrap=True)


def path_option(value: str) -> Path:
    """The parser of the commands' path options (a usage error, exit 2, for what cannot be meant): an empty
    string, which ``Path("")`` would read as the current folder (``.`` still names it), and a value that looks
    like an option (``-o --no-progress``: the path was forgotten; ``./-name`` still names such a folder)."""
    text = str(value)
    if not text.strip():
        raise typer.BadParameter("got ''; must name a path (. for the current folder)")
    if text.startswith("-"):
        raise typer.BadParameter(f"got {text!r}, an option, not a path: give the path first (./{text} for a "
                                 "name that starts with '-')")
    return Path(value)


@contextmanager
def options_named(names: dict[str, str]):
    """Within it, an :class:`InputError` on a library parameter (``speed_mps``) names the command-line option
    the user typed (``--speed``) instead: ``names`` maps the one to the other."""
    try:
        yield
    except InputError as exc:
        if exc.field not in names:
            raise
        raise InputError(names[exc.field], exc.value, exc.allowed) from None


def _click_exceptions(name: str) -> tuple[type[BaseException], ...]:
    """The class ``name`` of typer's vendored click and of click itself, where each exists."""
    found = []
    for module in ("typer._click.exceptions", "typer.exceptions", "click.exceptions"):
        try:
            cls = getattr(importlib.import_module(module), name, None)
        except ImportError:
            continue
        if isinstance(cls, type) and cls not in found:
            found.append(cls)
    return tuple(found)


_USAGE_ERRORS = _click_exceptions("UsageError")
_CLICK_ERRORS = _click_exceptions("ClickException")
_EXITS = _click_exceptions("Exit")
_ABORTS = _click_exceptions("Abort")


class _Session:
    """What the command that is running wants said if it is interrupted, and whether it said it."""

    def __init__(self) -> None:
        self.interrupt_note = "nothing was written"
        self.reported = False


_session = _Session()


def on_interrupt(note: str) -> None:
    """What ``interrupted; ...`` should add if Ctrl-C stops the command from now on (what was kept)."""
    _session.interrupt_note = note


def interruption_reported() -> None:
    """The command has printed its own account of an interruption (``main`` adds nothing)."""
    _session.reported = True


def one_line(text: str) -> str:
    """``text`` on one line: line breaks become ``"; "`` (a message is one line in a log or a CI summary)."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def _print_err(text: str) -> None:
    print(one_line(text), file=sys.stderr, flush=True)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"cosim {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Delayed consensus formation control: certify gains, fly them in JSBSim, compare with the ideal model."""


# Registration side effects: each module adds its commands to ``app``.
from cosim.cli import certify as _certify  # noqa: E402, F401
from cosim.cli import design as _design  # noqa: E402, F401
from cosim.cli import identify as _identify  # noqa: E402, F401
from cosim.cli import report as _report  # noqa: E402, F401
from cosim.cli import run as _run  # noqa: E402, F401
from cosim.cli import sweep as _sweep  # noqa: E402, F401


def _usage_error(exc: BaseException) -> int:
    """One line for a click usage error: the command, click's message (it names the option), a hint."""
    ctx = getattr(exc, "ctx", None)
    if type(exc).__name__ == "NoArgsIsHelpError":  # ``cosim`` (or a group) alone: the help, not an error
        print(ctx.get_help() if ctx is not None else exc.format_message())
        return EXIT_OK
    where = f"{ctx.command_path}: " if ctx is not None else ""
    hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
    _print_err(f"error: {where}{exc.format_message()}{hint}")
    return EXIT_BAD_INPUT


def _internal_error(exc: BaseException) -> int:
    """One line naming the bug; the full traceback in a temporary file."""
    text = "".join(traceback.format_exception(exc))
    try:
        with tempfile.NamedTemporaryFile("w", prefix="cosim-traceback-", suffix=".txt", delete=False) as f:
            f.write(text)
        where = f"full traceback in {f.name}"
    except OSError:  # nowhere to write it: the traceback goes to stderr after the line
        where = "full traceback below"
    _print_err(f"internal error: {type(exc).__name__}: {exc} (a bug in cosim; {where})")
    if where == "full traceback below":
        print(text, file=sys.stderr)
    return EXIT_INTERNAL_ERROR


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` console script.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (without the program name). Given: the exit code is returned (tests, scripts).
        ``None``: ``sys.argv[1:]`` is used and the process exits with the code.

    Returns
    -------
    int
        The exit code (module docstring).
    """
    global _session
    _session = _Session()
    previous = interrupts.install()  # a Ctrl-C during a Clarabel solve is otherwise lost (cosim.interrupts)
    try:
        rc = app(args=argv, standalone_mode=False, prog_name="cosim")
    except (InputError, FlightSetupError) as exc:
        _print_err(f"error: {exc}")
        rc = EXIT_BAD_INPUT
    except _USAGE_ERRORS as exc:
        rc = _usage_error(exc)
    except _EXITS as exc:
        rc = exc.exit_code
    except (KeyboardInterrupt, *_ABORTS):
        rc = EXIT_INTERRUPTED
    except _CLICK_ERRORS as exc:  # e.g. a file click could not open: the user's to fix
        _print_err(f"error: {exc.format_message()}")
        rc = EXIT_BAD_INPUT
    except Exception as exc:  # anything else is a bug in cosim
        rc = _internal_error(exc)
    finally:
        interrupts.restore(previous)
    rc = rc if isinstance(rc, int) else EXIT_OK
    if rc == EXIT_INTERRUPTED and not _session.reported:
        # typer turns Ctrl-C into exit code 130 without a word; say what happened and what is left
        _print_err(f"interrupted; {_session.interrupt_note}")
    if argv is None:
        sys.exit(rc)
    return rc
