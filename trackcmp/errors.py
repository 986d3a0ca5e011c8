"""Expected failures: bad input, a refused output, a damaged file.

Raise :class:`UserError` (or a subclass) for anything the user can fix; the command line's
top-level handler (:func:`report_failures`, installed by :mod:`trackcmp.cli`) prints it as one line ``trackcmp: error: ...`` and exits
with status 2.  It subclasses ``ValueError`` so the commands' existing ``except ValueError`` paths
keep reporting it the same way.  Any other exception is a bug: the handler prints the traceback,
the trackcmp version and the command line, and exits with status 1.  A command stops on bad input
with :func:`fail` (the same one line, exit status 2).
"""

from __future__ import annotations

from typing import NoReturn


class UserError(ValueError):
    """An expected failure with a one-line message for the user (exit status 2)."""


class OutputRefused(UserError):
    """An ``--out`` that the output policy (:mod:`trackcmp.outputs`) will not write or replace."""


class AlreadyReported(UserError):
    """Bad input that a child trackcmp process (a conversion of compare's) has already reported in
    its own one line: the command exits with status 2 and prints no second line."""


class BadField(UserError):
    """A bad value of a config field, raised by a typed config's validation (``TrainConfig``,
    ``EvaluationConfig``, ``GridConfig`` ...).  ``fields``: the field (or fields) the problem is about;
    ``problem``: the rest of the sentence ("must be at least 1; got 0").  Its message names the fields,
    for library users (``lr must be a positive number; got -1.0``); the command line names the options
    that set them instead (:func:`fail` with the command's table of :mod:`trackcmp.optionnames`)."""

    def __init__(self, fields, problem: str):
        self.fields = (fields,) if isinstance(fields, str) else tuple(fields)
        self.problem = problem
        super().__init__(self.say())

    def __reduce__(self):  # pickled whole (a worker process's error), not from its message
        return type(self), (self.fields, self.problem)

    def say(self, name=None) -> str:
        """The message, each field named by ``name(field)`` (default: the field itself)."""
        names = [name(f) if name else f for f in self.fields]
        subject = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        return subject + ("" if self.problem[:1] in ":;," else " ") + self.problem


class LimitExceeded(UserError):
    """An input or option beyond a documented bound (grid cells, memory, frame numbers)."""


class SequenceFormatError(UserError):
    """A file or directory that is not a readable trackcmp sequence (foreign, truncated, newer)."""


class WriteFailed(UserError):
    """An output that could not be written: a full disk, a quota, a read-only file system.  The
    message names the output the user asked for (``path``, never a temporary name) and ``why``; the
    writer has removed its own partial file first."""

    def __init__(self, path, why: str, advice: str = "free some space, or write elsewhere"):
        self.path, self.why, self.advice = path, why, advice
        super().__init__(f"cannot write {path}: {why}; nothing of this run was left there: {advice}")


class DamagedFile(UserError):
    """A truncated or corrupt input file (gzip, bz2, bag); the message names the file and byte offset."""


def fail(message, options: str | None = None) -> NoReturn:
    """The command line's way out of a command: print a clear error and exit with status 2 (bad
    input), without a traceback.  Library code raises :class:`UserError` instead.  ``message``: the
    text, or the exception caught (an :class:`AlreadyReported` one prints nothing more).
    ``options``: the command whose options set the config fields (a key of
    :data:`trackcmp.optionnames.OPTIONS`, e.g. ``"train"``): a :class:`BadField` then names the
    option the user typed (``--shown``), not the field (``shown``)."""
    import typer

    if isinstance(message, BadField) and options is not None:
        from .optionnames import option_of

        message = message.say(lambda field: option_of(options, field))
    if not isinstance(message, AlreadyReported):
        typer.echo(f"trackcmp: error: {one_line(message) if isinstance(message, BaseException) else message}", err=True)
    raise typer.Exit(code=2)


def model_from_json(model, text, source: str, what: str, root: str | None = "config"):
    """``model(**fields)`` of the JSON object in ``text`` (str, or bytes read from a file), for a config
    a user wrote.  ValueError beginning with ``source`` (a path, or what the text is) for text that is
    not JSON (or not UTF-8), JSON that is not an object (a ``what`` is one), and a field the model
    refuses (each named, :func:`validation_problems` with ``root``)."""
    import json

    from pydantic import ValidationError

    try:
        fields = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{source} is not valid JSON ({e})") from None
    if not isinstance(fields, dict):
        raise ValueError(f"{source}: a {what} is a JSON object, got {type(fields).__name__}")
    try:
        return model(**fields)
    except ValidationError as e:
        raise ValueError(f"{source}: bad {what}: {validation_problems(e, root)}") from None


def validation_problems(error, root: str | None = "config") -> str:
    """A pydantic ``ValidationError`` as one line, ``field: problem; ...`` (``root`` names a problem of
    the whole object; None: no name, where the message names its fields itself), without pydantic's
    "Value error, " prefix on our own validators' messages."""
    def say(err) -> str:
        where = ".".join(str(x) for x in err["loc"]) or root
        msg = err["msg"].removeprefix("Value error, ")
        return f"{where}: {msg}" if where else msg

    return "; ".join(say(err) for err in error.errors())


def report_failures():
    """The click group class of the ``trackcmp`` app: its ``invoke`` is the one top-level error handler.

    * :class:`UserError` (and the library's format errors, which subclass it): ``trackcmp: error:
      MESSAGE`` on one line, exit status 2;
    * a usage error (a bad or missing option or argument, ``typer.BadParameter``): the same one line,
      ``trackcmp: error: MESSAGE (see `trackcmp COMMAND --help`)``, exit status 2;
    * click's own exits (``typer.Exit``): unchanged;
    * a closed output pipe (``trackcmp ... --help | head``): silent, exit status 141 as a shell gives
      for SIGPIPE (the reader wanted no more; nothing failed);
    * anything else is a bug: the traceback, the trackcmp version and the command line, exit status 1.
    """
    import sys
    import traceback

    import typer
    from typer.core import TyperGroup
    from typer.exceptions import TyperException

    try:
        from typer._click.exceptions import NoArgsIsHelpError, UsageError
    except ImportError:  # a typer that uses click itself
        from click.exceptions import NoArgsIsHelpError, UsageError

    def usage_failure(e) -> NoReturn:
        if isinstance(e, NoArgsIsHelpError):  # `trackcmp` alone: the help, as asked for
            raise e
        where = f" (see `{e.ctx.command_path} --help`)" if e.ctx is not None else ""
        typer.echo(f"trackcmp: error: {one_line(e.format_message())}{where}", err=True)
        raise typer.Exit(code=2) from None

    class _TrackcmpGroup(TyperGroup):
        def parse_args(self, ctx, args):
            try:
                return super().parse_args(ctx, args)
            except UsageError as e:  # trackcmp's own options (``trackcmp --bogus``)
                usage_failure(e)

        def invoke(self, ctx):
            try:
                return super().invoke(ctx)
            except UsageError as e:  # a bad or missing option or argument: one line too, not a framed box
                usage_failure(e)
            except (typer.Exit, typer.Abort, TyperException):
                raise
            except UserError as e:
                fail(e)
            except BrokenPipeError:
                import os

                try:  # further writes (interpreter shutdown flushing stdout) must not raise again
                    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                except (OSError, ValueError):  # no real stdout (e.g. under a test runner)
                    pass
                raise typer.Exit(code=141) from None
            except Exception:
                from . import __version__

                traceback.print_exc()
                typer.echo(f"trackcmp {__version__} failed unexpectedly (a bug; please report it with the traceback above)\n"
                           f"command: {' '.join(sys.argv)}", err=True)
                raise typer.Exit(code=1) from None

    return _TrackcmpGroup


def one_line(e: BaseException) -> str:
    """The message of ``e`` on one line (a multi-line message keeps its first line and says how many more)."""
    text = str(e).strip() or type(e).__name__
    lines = text.splitlines()
    return lines[0] if len(lines) == 1 else f"{lines[0]} (+{len(lines) - 1} more lines)"
