"""``bbv completion SHELL``: tab completion for bash, zsh and fish.

The scripts are generated from the ``bbv`` parser itself by shtab, so every command,
subcommand, option and choice is there without a list to keep up. Arguments that name
something stored (a camera, a tour, job or site) complete from the database through
``bbv __complete cameras|definitions [--db URL]`` (:func:`complete_names`), which the
CLI's ``main`` routes here before parsing so that it shows in no help and no script's
command list. It reads without creating or upgrading anything, and prints nothing
where there is no database yet.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

SHELLS = ("bash", "zsh", "fish")

# What each completer looks up; the scripts pass the command line's --db along.
_NAME_KINDS = ("cameras", "definitions")

# One function per shell and kind. bash calls its function with the word being
# completed; zsh calls it inside _arguments (so it adds with compadd); fish runs the
# command substitution and takes one candidate a line.
_BASH = r"""
# bbv: names stored in the database ($1: cameras | definitions, $2: the word so far)
_bbv_names() {
  local db="" i
  for (( i = 1; i < ${#COMP_WORDS[@]}; i++ )); do
    case "${COMP_WORDS[i]}" in
      --db) db="${COMP_WORDS[i+1]-}" ;;
      --db=*) db="${COMP_WORDS[i]#--db=}" ;;
    esac
  done
  compgen -W "$(bbv __complete "$1" ${db:+--db "$db"} 2>/dev/null)" -- "$2"
}
_bbv_compgen_cameras() { _bbv_names cameras "$1"; }
_bbv_compgen_definitions() { _bbv_names definitions "$1"; }
"""

_ZSH = r"""
# bbv: names stored in the database ($1: cameras | definitions)
_bbv_names() {
  local db i
  local -a names
  for (( i = 1; i < ${#words}; i++ )); do
    case ${words[i]} in
      --db) db=${(Q)words[i+1]} ;;
      --db=*) db=${(Q)${words[i]#--db=}} ;;
    esac
  done
  names=(${(f)"$(bbv __complete $1 ${db:+--db} ${db:+$db} 2>/dev/null)"})
  compadd -a names
}
_bbv_cameras() { _bbv_names cameras }
_bbv_definitions() { _bbv_names definitions }
"""

_FISH = r"""
# bbv: names stored in the database ($argv[1]: cameras | definitions)
function __bbv_names
  set -l db
  set -l tokens (commandline -opc)
  set -l n (count $tokens)
  for i in (seq $n)
    switch $tokens[$i]
      case --db
        if test $i -lt $n
          set db --db $tokens[(math $i + 1)]
        end
      case '--db=*'
        set db --db (string replace -- --db= '' $tokens[$i])
    end
  end
  bbv __complete $argv[1] $db 2>/dev/null
end
"""


def _names_completer(kind: str) -> dict[str, Any]:
    return {
        "bash": f"_bbv_compgen_{kind}",
        "zsh": f"_bbv_{kind}",
        "fish": f"(__bbv_names {kind})",
        "preamble": {"bash": _BASH, "zsh": _ZSH, "fish": _FISH},
    }


CAMERAS = _names_completer("cameras")
DEFINITIONS = _names_completer("definitions")


def _completers() -> dict[tuple[str, bool], Any]:
    """The completion of each argument, by its dest and whether it is an option.

    The rest complete as shtab sees fit (choices, subcommands, nothing)."""
    import shtab

    return {
        ("camera", False): CAMERAS,  # control CAMERA
        ("camera", True): CAMERAS,  # --camera of tour preview and log
        ("name", False): DEFINITIONS,  # tour show / enable / disable / delete / ... NAME
        ("paths", False): shtab.FILE,  # YAML files or directories
        ("file", False): shtab.FILE,  # replay FILE
        ("dir", False): shtab.DIRECTORY,  # init DIR
        ("svg", True): shtab.FILE,
        ("config", True): shtab.FILE,
        ("tours", True): shtab.FILE,  # run --tours: files or directories
    }


_EPILOG = """\
Prints a completion script for SHELL: commands, subcommands, options and their
choices; camera names (control, --camera) and tour, job and site names (tour show,
enable, ...) come from the database, as --db on the line or $BBV_DB say.

install it (then open a new shell):
  bash  bbv completion bash > ~/.local/share/bash-completion/completions/bbv
        (system-wide: /usr/share/bash-completion/completions/bbv)
  zsh   bbv completion zsh > ~/.zfunc/_bbv
        with `fpath=(~/.zfunc $fpath)` before `compinit` in ~/.zshrc
  fish  bbv completion fish > ~/.config/fish/completions/bbv.fish
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "completion",
        help="print a shell completion script (bash, zsh, fish)",
        description="Print a tab-completion script for bash, zsh or fish.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("shell", choices=SHELLS, metavar="SHELL", help="bash, zsh or fish")
    p.set_defaults(handler=_completion)


def _completion(args: argparse.Namespace) -> int:
    sys.stdout.write(script(args.shell))
    return 0


def script(shell: str) -> str:
    """The completion script for ``shell``, from the whole ``bbv`` parser."""
    import shtab

    from scheduler.cli import build_parser

    parser = build_parser(None)
    _attach(parser, _completers())
    text: str = shtab.complete(parser, shell=shell)
    return text if text.endswith("\n") else text + "\n"


def _attach(parser: argparse.ArgumentParser, completers: dict[tuple[str, bool], Any]) -> None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                _attach(child, completers)
            continue
        completer = completers.get((action.dest, bool(action.option_strings)))
        if completer is not None:
            action.complete = completer  # type: ignore[attr-defined]


# --- bbv __complete ---------------------------------------------------------------


def complete_names(argv: Sequence[str]) -> int:
    """``bbv __complete cameras|definitions [--db URL]``: stored names, one a line.

    Exit 0 with no output where the SQLite file does not exist (nothing applied yet):
    completion must not create it, nor upgrade a schema. Any other failure is one line
    on stderr (the scripts discard it) and exit 1; a usage error exits 2.
    """
    parser = argparse.ArgumentParser(prog="bbv __complete", add_help=False)
    parser.add_argument("kind", choices=_NAME_KINDS)
    parser.add_argument("--db", metavar="URL")
    try:
        args = parser.parse_args(list(argv))
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else 2
    from scheduler.errors import BbvError

    try:
        names = _stored_names(args.kind, args.db)
    except BbvError as err:
        print(f"bbv: error: {err}", file=sys.stderr)
        return 1
    for name in names:
        print(name)
    return 0


def _stored_names(kind: str, url: str | None) -> list[str]:
    from scheduler.store.db import Database

    url = _url(url)
    if url is None:
        return []
    db = Database(url, busy_timeout=1.0, connect_timeout=1.0)
    try:
        from scheduler.store.repo import TourRepository

        repo = TourRepository(db, validator=None, next_runs=None)
        if kind == "cameras":
            names = [camera.name for camera in repo.cameras()]
        else:
            names = [info.name for info in repo.definitions()]
        return sorted(set(names))
    finally:
        db.close()


def _url(url: str | None) -> str | None:
    """The database URL, or None for a SQLite file that does not exist yet."""
    import os

    import platformdirs
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    from scheduler.errors import StoreError
    from scheduler.store.db import APP_NAME, DEFAULT_FILE, ENV_VAR

    # Not db.resolve_url: its default creates the data directory.
    url = url or os.environ.get(ENV_VAR) or None
    if url is None:
        path = Path(platformdirs.user_data_dir(APP_NAME)) / DEFAULT_FILE
        return f"sqlite:///{path}" if path.is_file() else None
    try:
        parsed = make_url(url)
    except ArgumentError as err:
        raise StoreError(f"not a database URL: {url!r}") from err
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database or ""
        if database in ("", ":memory:") or not Path(database).is_file():
            return None
    return url
