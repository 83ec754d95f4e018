"""The one way every monodr command turns an expected failure into ``PROG: error: ...`` and exit 2.

Expected failures are bad input and unusable output places: a missing or malformed file, a
value out of range, a folder that cannot be written. Commands raise ``CommandError`` for them
(or let ``OSError`` through, which is expected too: a read-only disk, a full disk), and
``run_command`` prints one line and returns 2. Anything else is a bug and keeps its traceback.

This module imports nothing heavy, so the data tools stay quick to start.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import tempfile
from functools import wraps
from pathlib import Path
from typing import BinaryIO, Callable, Sequence

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


class CommandError(Exception):
    """An expected failure of a command; its message is printed as one line."""


def describe_os_error(error: OSError) -> str:
    """One line for an ``OSError``: the path, then what the system said."""
    reason = error.strerror or errno.errorcode.get(error.errno or 0, "") or str(error)
    if error.filename is not None:
        return f"{error.filename}: {reason}"
    return reason


def run_command(prog: str, main: Callable[[Sequence[str] | None], int], argv: Sequence[str] | None = None) -> int:
    """Run ``main(argv)``; expected failures become one line on stderr and exit status 2."""
    try:
        return int(main(argv) or 0)
    except CommandError as error:
        message = str(error)
    except OSError as error:
        message = describe_os_error(error)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"{prog}: error: {message.splitlines()[0] if message else 'failed'}", file=sys.stderr)
    return EXIT_BAD_INPUT


def command(prog: str) -> Callable:
    """Decorator: ``@command("fit-kitti") def main(argv=None) -> int`` runs through ``run_command``."""

    def wrap(main: Callable[[Sequence[str] | None], int]) -> Callable[[Sequence[str] | None], int]:
        @wraps(main)
        def entry(argv: Sequence[str] | None = None) -> int:
            return run_command(prog, main, argv)

        entry.unwrapped = main  # type: ignore[attr-defined]
        return entry

    return wrap


def writable_folder(path: Path, flag: str) -> Path:
    """Create ``path`` if needed and check it can be written; ``CommandError`` naming ``flag`` if not."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CommandError(f"{flag} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CommandError(f"{flag} {path}: cannot create the folder ({error.strerror or error})") from None
    _probe(path, f"{flag} {path}: folder is not writable")
    return path


def _probe(folder: Path, message: str) -> None:
    """``CommandError(message (reason))`` unless a file can be created in ``folder``: a real
    probe, not os.access, since root passes access checks on read-only mounts."""
    try:
        handle, probe = tempfile.mkstemp(prefix=".monodr-write-probe", dir=folder)
        os.close(handle)
        os.unlink(probe)
    except OSError as error:
        raise CommandError(f"{message} ({error.strerror or error})") from None


def check_output_folder(path: Path, flag: str) -> Path:
    """Check that ``path`` is, or can be created as, a writable folder, creating nothing: a
    command checks every input first and makes its output folder only once it has work, so a
    command that fails on bad input leaves no empty folder behind."""
    path = Path(path)
    if path.exists():
        return writable_folder(path, flag)
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise CommandError(f"{flag} {path}: {parent} exists and is not a folder")
    _probe(parent, f"{flag} {path}: cannot create the folder in {parent}")
    return path


def existing_file(path: Path, flag: str) -> Path:
    """``path`` if it is a readable file, else ``CommandError`` naming ``flag``."""
    path = Path(path)
    if not path.exists():
        raise CommandError(f"{flag} {path}: no such file")
    if not path.is_file():
        raise CommandError(f"{flag} {path}: not a file")
    if not os.access(path, os.R_OK):
        raise CommandError(f"{flag} {path}: not readable")
    return path


def add_config_options(parser: argparse.ArgumentParser, base: str, config_example: str, set_example: str) -> None:
    """``--config FILE`` (the keys to change from the defaults, which ``base`` documents) and
    ``--set KEY=VALUE ...`` (single keys after it, into ``args.overrides``; see
    ``config_file.parse_overrides``): one form for every command with a config."""
    parser.add_argument(
        "--config",
        help=f"a shipped config by name, or a YAML file of the keys to change from the defaults ({base}), "
        f"e.g. {config_example}",
    )
    parser.add_argument(
        "--set",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help=f"change single config keys after --config, e.g. --set {set_example}",
    )


def config_file(value: str | Path, family: str, flag: str = "--config") -> Path:
    """A ``--config`` value as a path: an existing YAML file, or the short name of a shipped
    config of ``family`` (``configs.short_names``), found from any folder and from an installed
    wheel. Else ``CommandError`` naming both forms."""
    from configs import by_name, short_names

    path = Path(value)
    if path.is_file():
        return path
    shipped = by_name(str(value), family)
    if shipped is not None:
        return shipped
    if path.exists():
        raise CommandError(f"{flag} {value}: not a file")
    raise CommandError(f"{flag} {value}: no such file, nor a shipped config (names: {', '.join(short_names(family))})")


def existing_folder(path: Path, flag: str) -> Path:
    """``path`` if it is a folder, else ``CommandError`` naming ``flag``."""
    path = Path(path)
    if not path.is_dir():
        raise CommandError(f"{flag} {path}: {'not a folder' if path.exists() else 'no such folder'}")
    return path


def atomic_write(path: Path, write: Callable[[BinaryIO], object]) -> None:
    """Call ``write(handle)`` on a temporary file beside ``path``, then rename it over ``path``:
    readers (and a rerun after kill -9 or a full disk) never see half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """``atomic_write`` of ``data``."""
    atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: Path, text: str) -> None:
    """``atomic_write_bytes`` for UTF-8 text."""
    atomic_write_bytes(path, text.encode("utf-8"))


class CommandParser(argparse.ArgumentParser):
    """argparse, with usage mistakes reported like every other expected error: one line, exit 2."""

    def error(self, message: str):  # type: ignore[override]
        raise CommandError(f"{message} (see {self.prog} --help)")
