"""Where the engine gets its site, tours and jobs, and how it notices they changed.

The database is the source of truth (:class:`StoreSource`: the enabled definitions,
and the store's ``generation``, a number every committed change bumps). For a quick
start, or a site kept in files only, :class:`FileSource` reads YAML files and
directories and notices a change by their modification times and sizes. Either way
``generation()`` is cheap and polled every few seconds; ``load()`` is called only when
it moved.

``--config site.yaml`` puts a site file in front of either: :class:`SiteOverride`
takes the site from the file and the tours and jobs from the other source.

A source backed by the database can also switch a definition on or off
(:class:`Switchable`: what ``POST /tours/NAME/enable`` and the MQTT switch go
through); files cannot, and the engine says so.
"""

from __future__ import annotations

import hashlib
import sysconfig
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast, runtime_checkable

from scheduler.errors import NotFoundError, TourError
from scheduler.tour.loader import bundle_from_documents, load_paths
from scheduler.tour.model import Bundle, DefinitionKind

APP_NAME = "bbv-scheduler"


@dataclass(frozen=True)
class Loaded:
    """A validated bundle, the generation it was read at, and each routine's revision."""

    bundle: Bundle
    generation: str
    revisions: Mapping[str, int] = field(default_factory=dict)


class DefinitionSource(Protocol):
    #: for logs: where definitions come from
    description: str

    def generation(self) -> str:
        """Changes whenever the definitions do (cheap: polled every few seconds)."""
        ...

    def load(self) -> Loaded: ...


class RepositoryLike(Protocol):
    """What the engine reads from ``scheduler.store.TourRepository``."""

    def enabled_definitions(self) -> Sequence[Any]: ...

    def generation(self) -> int: ...


class SwitchingRepository(RepositoryLike, Protocol):
    """A repository that can also switch a definition (``TourRepository`` does)."""

    def show(self, name: str, *, kind: str | None = None) -> Any: ...

    def set_enabled(
        self, name: str, enabled: bool, *, changed_by: str, kind: str | None = None
    ) -> Any: ...


@dataclass(frozen=True)
class Switched:
    """A definition switched on or off: its revision now, and whether that changed it."""

    kind: str
    name: str
    enabled: bool
    revision: int
    changed: bool


@runtime_checkable
class Switchable(Protocol):
    """A source whose definitions can be enabled and disabled (the database's)."""

    def set_enabled(self, name: str, enabled: bool, changed_by: str) -> Switched: ...


class StoreSource:
    """Enabled definitions from the database."""

    def __init__(self, repo: RepositoryLike, display_url: str = "the database") -> None:
        self._repo = repo
        self.description = display_url

    def generation(self) -> str:
        return f"db:{self._repo.generation()}"

    def documents(self) -> tuple[list[tuple[DefinitionKind, dict[str, Any]]], dict[str, int]]:
        infos = list(self._repo.enabled_definitions())
        docs = [(cast(DefinitionKind, i.kind), dict(i.document)) for i in infos]
        revisions = {i.name: int(i.revision) for i in infos if i.kind != "site"}
        return docs, revisions

    def set_enabled(self, name: str, enabled: bool, changed_by: str) -> Switched:
        """Enable or disable a tour, job or alarm, as ``bbv tour enable|disable`` does."""
        repo = self._repo
        if not hasattr(repo, "set_enabled"):
            raise NotFoundError(f"{self.description} cannot switch definitions")
        switching = cast(SwitchingRepository, repo)
        before = switching.show(name)
        after = switching.set_enabled(name, enabled, changed_by=changed_by, kind=before.kind)
        return Switched(
            str(after.kind),
            str(after.name),
            bool(after.enabled),
            int(after.revision),
            after.revision != before.revision,
        )

    def has_site(self) -> bool:
        return any(i.kind == "site" for i in self._repo.enabled_definitions())

    def load(self) -> Loaded:
        generation = self.generation()
        docs, revisions = self.documents()
        if not any(kind == "site" for kind, _ in docs):
            raise NotFoundError(
                f"{self.description} holds no site yet: apply one with `bbv tour apply "
                f"tours/`, or run from files with `bbv run --tours DIR`"
            )
        return Loaded(bundle_from_documents(docs), generation, revisions)


def _yaml_files(paths: Sequence[Path]) -> list[Path]:
    files: list[Path] = []
    for path in paths:
        if path.is_dir():
            files.extend(sorted(p for p in path.rglob("*") if p.suffix in (".yaml", ".yml")))
        else:
            files.append(path)
    return files


def _stamp(files: Sequence[Path]) -> str:
    digest = hashlib.blake2b(digest_size=12)
    for file in files:
        try:
            st = file.stat()
            digest.update(f"{file}\0{st.st_mtime_ns}\0{st.st_size}\n".encode())
        except OSError:
            digest.update(f"{file}\0missing\n".encode())
    return digest.hexdigest()


class FileSource:
    """Definitions from YAML files and directories (every definition counts as enabled)."""

    def __init__(self, paths: Sequence[str | Path]) -> None:
        self.paths = [Path(p) for p in paths]
        self.description = " ".join(str(p) for p in self.paths)

    def generation(self) -> str:
        return f"files:{_stamp(_yaml_files(self.paths))}"

    def load(self) -> Loaded:
        generation = self.generation()
        return Loaded(load_paths(self.paths), generation, {})


class SiteOverride:
    """The site from a file, the tours and jobs from another source."""

    def __init__(self, site_file: str | Path, routines: StoreSource | FileSource) -> None:
        self.site_file = Path(site_file)
        self._routines = routines
        self.description = f"{self.site_file} + {routines.description}"

    def generation(self) -> str:
        return f"{_stamp([self.site_file])}+{self._routines.generation()}"

    @property
    def routines(self) -> StoreSource | FileSource:
        return self._routines

    def load(self) -> Loaded:
        generation = self.generation()
        if isinstance(self._routines, FileSource):
            bundle = load_paths([self.site_file, *self._routines.paths])
            return Loaded(bundle, generation, {})
        site = load_paths([self.site_file]).site
        docs, revisions = self._routines.documents()
        routines = [(kind, doc) for kind, doc in docs if kind != "site"]
        site_doc: tuple[DefinitionKind, dict[str, Any]] = ("site", site.model_dump(mode="json"))
        return Loaded(bundle_from_documents([site_doc, *routines]), generation, revisions)


def switchable(source: DefinitionSource) -> Switchable | None:
    """What switches ``source``'s definitions on and off; None: they are read only
    (files: ``--tours``, ``--demo``)."""
    if isinstance(source, SiteOverride):
        source = source.routines
    if isinstance(source, FileSource):
        return None
    return source if isinstance(source, Switchable) else None


def example_dir() -> Path:
    """The example site shipped with the project (``tours/``)."""
    root = Path(__file__).resolve().parents[2]
    candidates = [root / "tours"] if (root / "pyproject.toml").is_file() else []
    for scheme in (sysconfig.get_default_scheme(), sysconfig.get_preferred_scheme("user")):
        candidates.append(Path(sysconfig.get_path("data", scheme)) / "share" / APP_NAME / "tours")
    for candidate in candidates:
        if (candidate / "site.yaml").is_file():
            return candidate
    searched = ", ".join(str(c) for c in candidates)
    raise TourError(
        f"no site configured and no example site found (looked in {searched}): give "
        f"--config site.yaml, --tours DIR, or apply a site with `bbv tour apply`"
    )
