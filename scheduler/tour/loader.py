"""Tour files (YAML) and stored documents -> a validated :class:`Bundle`, or every error.

A file says what it holds by its top-level keys, any of::

    site:    the one site (exactly one across all files)
    tours:   name -> tour
    jobs:    name -> maintenance job
    relays:  name -> relay schedule (stored as a job of type relay)
    alarms:  name -> alarm (presets on events)

Paths may be files or directories (every ``*.yaml`` / ``*.yml`` below, in name
order). Everything is checked before anything is returned: YAML syntax, the schema of
each definition, references between them (:mod:`scheduler.tour.checks`), and, given
``now``, the calendar checks over the next ``horizon`` (overlaps, relay on-times, bus
load). All problems of all files come back at once in one
:class:`scheduler.errors.ValidationError`, one line each::

    tours/night.yaml:14:16: tours.night.steps[2].dwell: dwell '10' has no unit; write 10s, ...
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

from pydantic import BaseModel
from pydantic import ValidationError as PydanticValidationError

from scheduler.errors import ValidationError
from scheduler.tour import checks
from scheduler.tour.collector import collector_paused
from scheduler.tour.documents import definitions, to_yaml
from scheduler.tour.fields import suggest
from scheduler.tour.model import (
    JOB_ADAPTER,
    Alarm,
    Bundle,
    Definition,
    DefinitionKind,
    MaintenanceJob,
    Mark,
    Origin,
    RelayJob,
    Site,
    Tour,
)
from scheduler.tour.problems import Problem, format_problems, from_pydantic
from scheduler.tour.yamlsource import Parsed, YamlSyntaxError, parse_yaml

__all__ = [
    "DEFAULT_HORIZON",
    "SECTIONS",
    "Bundle",
    "Definition",
    "bundle_from_documents",
    "definitions",
    "load_paths",
    "load_texts",
    "to_yaml",
]

SECTIONS = ("site", "tours", "jobs", "relays", "alarms")
DEFAULT_HORIZON = checks.DEFAULT_HORIZON
_ROUTINE_MODELS: dict[str, type[BaseModel]] = {
    "tours": Tour,
    "jobs": MaintenanceJob,
    "relays": RelayJob,
    "alarms": Alarm,
}
_SECTION_WORDS = {"tours": "tour", "jobs": "job", "relays": "relay", "alarms": "alarm"}
_KIND_SECTIONS = {"tour": "tours", "job": "jobs", "relay": "relays", "alarm": "alarms"}


@dataclass
class _Entry:
    section: str
    name: str
    body: Any
    file: str
    key_mark: Mark | None


@dataclass
class _Collected:
    entries: list[_Entry]
    origins: dict[tuple[str, str], Origin]
    file_problems: list[tuple[str, Mark | None, str]]
    problems: list[Problem]
    # The first tour, job or relay of each name (a scan of ``entries`` for each new
    # name took 1.7 s of 5,000 tours' 14 s under cProfile).
    routines: dict[str, _Entry] = field(default_factory=dict)
    # Cameras of a second site: (refused): routines naming them are not reported too.
    elsewhere: set[str] = field(default_factory=set)


def load_paths(
    paths: Sequence[str | Path],
    *,
    now: datetime | None = None,
    horizon: timedelta = DEFAULT_HORIZON,
    site_fallback: Callable[[], tuple[str, str] | None] | None = None,
) -> Bundle:
    """Load and validate files and directories; ValidationError lists every problem.

    Without ``now`` only the checks that need no calendar run (schema, references,
    relay step limits); with it, the overlap, relay on-time and bus load checks over
    ``[now, now + horizon)`` run too. When no file holds a site, ``site_fallback`` may
    give one as ``(name to show, YAML text)`` (the database's, for ``bbv tour apply``).
    """
    texts: dict[str, str] = {}
    unreadable: list[tuple[str, Mark | None, str]] = []
    for shown, path in _files(paths, unreadable):
        try:
            raw = path.read_bytes()
        except OSError as err:
            unreadable.append((shown, None, f"cannot read: {_reason(err)}"))
            continue
        try:
            texts[shown] = raw.decode("utf-8")
        except UnicodeDecodeError as err:
            unreadable.append((shown, _byte_mark(raw, err.start), _not_utf8(raw, err)))
    return _load(
        texts,
        unreadable,
        now=now,
        horizon=horizon,
        where=_joined(paths),
        site_fallback=site_fallback,
    )


def load_texts(
    files: Mapping[str, str],
    *,
    now: datetime | None = None,
    horizon: timedelta = DEFAULT_HORIZON,
) -> Bundle:
    """Like :func:`load_paths` for texts in memory (``{shown file name: YAML text}``)."""
    return _load(dict(files), [], now=now, horizon=horizon, where=", ".join(files) or "(none)")


def bundle_from_documents(
    documents: Iterable[tuple[DefinitionKind, Mapping[str, Any]] | Definition],
    *,
    now: datetime | None = None,
    horizon: timedelta = DEFAULT_HORIZON,
) -> Bundle:
    """A bundle from stored documents (``Definition.document``), validated again.

    The same checks run as for files; messages name the definition and field
    (``tours.night.steps[2].dwell: ...``) since there is no file to point at.
    """
    with collector_paused():
        return _from_documents(documents, now=now, horizon=horizon)


def _from_documents(
    documents: Iterable[tuple[DefinitionKind, Mapping[str, Any]] | Definition],
    *,
    now: datetime | None,
    horizon: timedelta,
) -> Bundle:
    problems: list[Problem] = []
    sites: list[Site] = []
    tours: dict[str, Tour] = {}
    jobs: dict[str, MaintenanceJob | RelayJob] = {}
    alarms: dict[str, Alarm] = {}
    taken: dict[str, str] = {}
    for item in documents:
        kind, doc = (item.kind, item.document) if isinstance(item, Definition) else item
        doc = dict(doc)
        name = str(doc.get("name", "?"))
        if kind == "site":
            prefix: tuple[str | int, ...] = ("site",)
            try:
                sites.append(Site.model_validate(doc))
            except PydanticValidationError as err:
                problems.extend(from_pydantic(err, doc, prefix, Site))
            continue
        if kind not in _KIND_SECTIONS:
            problems.append(
                Problem((name,), f"unknown kind {kind!r}; use site, tour, job, relay or alarm")
            )
            continue
        section = _KIND_SECTIONS[kind]
        if kind == "relay":
            doc.setdefault("type", "relay")
        if name in taken:
            problems.append(Problem((section, name), f"name {name!r} is used twice"))
            continue
        taken[name] = section
        try:
            if kind == "tour":
                tours[name] = Tour.model_validate(doc)
            elif kind == "alarm":
                alarms[name] = Alarm.model_validate(doc)
            else:
                jobs[name] = JOB_ADAPTER.validate_python(doc)
        except PydanticValidationError as err:
            model = _ROUTINE_MODELS[section]
            problems.extend(from_pydantic(err, doc, (section, name), model))
    if len(sites) != 1:
        problems.append(Problem(("site",), f"expected one site document, got {len(sites)}"))
        raise ValidationError(format_problems(problems, {}))
    bundle = Bundle(site=sites[0], tours=tours, jobs=jobs, alarms=alarms)
    # As for files: references always, the calendar only for otherwise clean documents.
    problems.extend(checks.check_bundle(bundle, now=None if problems else now, horizon=horizon))
    if problems:
        raise ValidationError(format_problems(problems, {}))
    return bundle


# --- files ------------------------------------------------------------------------


def _joined(paths: Sequence[str | Path]) -> str:
    return " ".join(str(p) for p in paths) or "(no paths)"


def _byte_mark(raw: bytes, offset: int) -> Mark:
    """Line and column (in characters of the text before it) of byte ``offset``."""
    line_start = raw.rfind(b"\n", 0, offset) + 1
    column = len(raw[line_start:offset].decode("utf-8", errors="replace")) + 1
    return Mark(raw.count(b"\n", 0, offset) + 1, column)


def _not_utf8(raw: bytes, err: UnicodeDecodeError) -> str:
    return f"not UTF-8 text (byte 0x{raw[err.start]:02x}); save the file as UTF-8"


def _reason(err: BaseException) -> str:
    if isinstance(err, OSError) and err.strerror:
        return err.strerror.lower()
    return str(err)


def _files(
    paths: Sequence[str | Path], problems: list[tuple[str, Mark | None, str]]
) -> list[tuple[str, Path]]:
    """``(name as shown, path)`` for each YAML file, each file once."""
    out: list[tuple[str, Path]] = []
    seen: set[Path] = set()
    if not paths:
        problems.append(("(no paths)", None, "give one or more files or directories"))
    for given in paths:
        path = Path(given)
        if path.is_dir():
            found = sorted(
                p for p in path.rglob("*") if p.suffix in (".yaml", ".yml") and p.is_file()
            )
            if not found:
                problems.append((str(given), None, "no .yaml or .yml files in this directory"))
            for file in found:
                shown = str(Path(given) / file.relative_to(path))
                key = file.resolve()
                if key not in seen:
                    seen.add(key)
                    out.append((shown, file))
        elif path.exists():
            key = path.resolve()
            if key not in seen:
                seen.add(key)
                out.append((str(given), path))
        else:
            problems.append((str(given), None, "no such file or directory"))
    return out


def _load(
    texts: dict[str, str],
    file_problems: list[tuple[str, Mark | None, str]],
    *,
    now: datetime | None,
    horizon: timedelta,
    where: str,
    site_fallback: Callable[[], tuple[str, str] | None] | None = None,
) -> Bundle:
    with collector_paused():
        return _load_all(
            texts, file_problems, now=now, horizon=horizon, where=where, site_fallback=site_fallback
        )


def _load_all(
    texts: dict[str, str],
    file_problems: list[tuple[str, Mark | None, str]],
    *,
    now: datetime | None,
    horizon: timedelta,
    where: str,
    site_fallback: Callable[[], tuple[str, str] | None] | None,
) -> Bundle:
    collected = _Collected([], {}, list(file_problems), [])
    for file, text in texts.items():
        _collect_file(file, text, collected)
    site_entries = [e for e in collected.entries if e.section == "site"]
    if not site_entries and site_fallback is not None:
        fallback = site_fallback()
        if fallback is not None:
            _collect_file(*fallback, collected)
            site_entries = [e for e in collected.entries if e.section == "site"]
    if not site_entries and not collected.file_problems:
        collected.file_problems.append(
            (where, None, "no site found; one file needs a top-level site: (see tours/site.yaml)")
        )
    site = _validate_site(site_entries[0], collected) if site_entries else None
    tours: dict[str, Tour] = {}
    jobs: dict[str, MaintenanceJob | RelayJob] = {}
    alarms: dict[str, Alarm] = {}
    for entry in collected.entries:
        if entry.section == "site":
            continue
        routine = _validate_routine(entry, collected, site)
        if isinstance(routine, Tour):
            tours[entry.name] = routine
        elif isinstance(routine, MaintenanceJob | RelayJob):
            jobs[entry.name] = routine
        elif isinstance(routine, Alarm):
            alarms[entry.name] = routine
    bundle = None
    if site is not None:
        bundle = Bundle(
            site=site, tours=tours, jobs=jobs, origins=dict(collected.origins), alarms=alarms
        )
        clean = not collected.problems and not collected.file_problems
        collected.problems.extend(
            checks.check_bundle(
                bundle,
                now=now if clean else None,
                horizon=horizon,
                elsewhere=collected.elsewhere,
            )
        )
    if collected.problems or collected.file_problems or bundle is None:
        lines = format_problems(
            collected.problems, collected.origins, file_problems=collected.file_problems
        )
        raise ValidationError(lines or [f"{where}: invalid"])
    return bundle


def _collect_file(file: str, text: str, out: _Collected) -> None:
    try:
        parsed = parse_yaml(text)
    except YamlSyntaxError as err:
        out.file_problems.append((file, err.mark, f"not valid YAML: {err.message}"))
        return
    data = parsed.data
    root = parsed.values.get(()) or Mark(1, 1)
    if data is None:
        if not text.strip():
            what = "the file is empty"
        elif _only_comments(text):
            what = "the file holds only comments"
        else:
            what = "the file's document is empty (null)"
        out.file_problems.append(
            (file, root, f"{what}; expected top-level site:, tours:, jobs:, relays: or alarms:")
        )
        return
    if not isinstance(data, dict):
        out.file_problems.append(
            (
                file,
                root,
                "expected a mapping with site:, tours:, jobs:, relays: or alarms: at the top",
            )
        )
        return
    for key, value in data.items():
        key_mark = parsed.keys.get((key,))
        if key not in SECTIONS:
            out.file_problems.append(
                (file, key_mark, f"unknown top-level key {key!r}{_tip(key, SECTIONS)}")
            )
            continue
        if key == "site":
            _collect_site(file, value, parsed, key_mark, out)
            continue
        if not isinstance(value, dict):
            word = _SECTION_WORDS[key]
            shape = "a list" if isinstance(value, list) else repr(value)
            out.file_problems.append(
                (
                    file,
                    parsed.values.get((key,), key_mark),
                    f"{key}: must map each {word} name to its definition "
                    f"(night-perimeter: {{...}}), not {shape}",
                )
            )
            continue
        for name, body in value.items():
            _collect_routine(file, key, name, body=body, parsed=parsed, out=out)


def _only_comments(text: str) -> bool:
    return all(not line.strip() or line.lstrip().startswith("#") for line in text.splitlines())


def _tip(word: str, choices: Sequence[str]) -> str:
    hint = suggest(word, list(choices))
    return hint or f"; expected {', '.join(choices)}"


def _origin(file: str, parsed: Parsed) -> Origin:
    return Origin(file=file, values=parsed.values, keys=parsed.keys)


def _collect_site(
    file: str, body: Any, parsed: Parsed, key_mark: Mark | None, out: _Collected
) -> None:
    first = next((e for e in out.entries if e.section == "site"), None)
    if first is not None:
        where = f"{first.file}:{first.key_mark.line}" if first.key_mark else first.file
        out.file_problems.append(
            (file, key_mark, f"a second site: (the first is at {where}); give one site only")
        )
        cameras = body.get("cameras") if isinstance(body, dict) else None
        if isinstance(cameras, dict):
            out.elsewhere.update(str(name) for name in cameras)
        return
    out.entries.append(_Entry("site", "", body, file, key_mark))
    out.origins[("site", "")] = _origin(file, parsed)


def _collect_routine(
    file: str, section: str, name: str, *, body: Any, parsed: Parsed, out: _Collected
) -> None:
    key_mark = parsed.keys.get((section, name))
    clash = out.routines.get(name)
    if clash is not None:
        where = f"{clash.file}:{clash.key_mark.line}" if clash.key_mark else clash.file
        word = _SECTION_WORDS[clash.section]
        out.file_problems.append(
            (file, key_mark, f"name {name!r} is taken by {word} {name} at {where}")
        )
        return
    out.routines[name] = _Entry(section, name, body, file, key_mark)
    out.entries.append(out.routines[name])
    out.origins[(section, name)] = _origin(file, parsed)


def _validate_site(entry: _Entry, out: _Collected) -> Site | None:
    if not isinstance(entry.body, dict):
        out.problems.append(Problem(("site",), "site: must be a mapping (name:, timezone:, ...)"))
        return None
    try:
        return Site.model_validate(entry.body)
    except PydanticValidationError as err:
        out.problems.extend(from_pydantic(err, entry.body, ("site",), Site))
        return None


def _validate_routine(entry: _Entry, out: _Collected, site: Site | None) -> BaseModel | None:
    prefix = (entry.section, entry.name)
    word = _SECTION_WORDS[entry.section]
    if not isinstance(entry.body, dict):
        what = "on:, cameras:, goto:" if entry.section == "alarms" else "cameras:, schedule:"
        article = "an" if word[0] in "aeiou" else "a"
        out.problems.append(Problem(prefix, f"{article} {word} must be a mapping ({what}, ...)"))
        return None
    if "name" in entry.body:
        out.problems.append(
            Problem(
                (*prefix, "name"),
                f"the name is the key above ({entry.name!r}); drop name:",
                at_key=True,
            )
        )
        return None
    body = {**entry.body, "name": entry.name}
    model = _ROUTINE_MODELS[entry.section]
    try:
        return model.model_validate(body)
    except PydanticValidationError as err:
        for found in from_pydantic(err, body, prefix, model):
            if found.path == (*prefix, "name"):
                found = Problem(prefix, found.message, at_key=True)  # noqa: PLW2901
            out.problems.append(found)
        if site is not None:
            # The rest of this definition is unusable, but its camera names can still
            # be checked, so one run shows every mistake.
            found_names = checks.check_camera_names(
                site, prefix, body.get("cameras"), elsewhere=out.elsewhere
            )
            out.problems.extend(found_names[1])
        return None
