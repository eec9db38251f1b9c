"""The registry of parameter sections: which sections exist, in which order, with which keys.

A section is declared beside the code that reads it and registered with
:func:`register_section`. The modules that register the installed sections are named in the
entry-point group :data:`PARAMETER_GROUP` (``section name = module``); on the first look-up the
registry imports every one of them, so the schema is complete whichever module a process
imported first (a controller node knows the ``canopen`` section before, or without, loading
the canopen402 driver). A section is listed by its ``order``, then by name, never by the order
of the imports. A section nobody registered is unknown: a file naming it is refused, as is an
unknown key of a known section.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator, Mapping, Sequence
from importlib.metadata import EntryPoint, entry_points

from ehs_control.core.errors import ConfigError
from ehs_control.core.params.schema import Param

__all__ = ["DRIVER_ORDER", "PARAMETER_GROUP", "SCHEMA", "register_section"]

#: Entry-point group naming the modules that register the installed sections.
PARAMETER_GROUP = "ehs_control.parameters"

#: The ``order`` of a driver's section (and the default): after the stack's own (10-50).
DRIVER_ORDER = 100


class SectionRegistry(Mapping[str, dict[str, Param]]):
    """``{section: {dotted name: Param}}`` of every registered section, in order.

    Read-only as a mapping; sections are added with :meth:`register`. The entry points of
    :data:`PARAMETER_GROUP` are loaded on the first read.
    """

    def __init__(self, group: str = PARAMETER_GROUP) -> None:
        self._group = group
        self._sections: dict[str, dict[str, Param]] = {}
        self._order: dict[str, int] = {}
        self._names: list[str] | None = None
        self._loaded = False
        self._loading = False  # this thread is importing the entry points' modules
        self._lock = threading.RLock()

    def register(self, name: str, params: Sequence[Param], order: int = DRIVER_ORDER) -> None:
        """Add section ``name``; :class:`ConfigError` if it exists or repeats a key."""
        section = {p.name: p for p in params}
        if len(section) != len(params):
            repeated = sorted({p.name for p in params if sum(q.name == p.name for q in params) > 1})
            raise ConfigError(f"section {name!r} declares {', '.join(repeated)} twice")
        with self._lock:
            if name in self._sections:
                raise ConfigError(f"section {name!r} exists already")
            self._sections[name] = section
            self._order[name] = order
            self._names = None

    def _load(self) -> None:
        """Import every module of the entry-point group once (each registers its section).

        Another thread waits until they are all in; the importing thread itself, re-entering
        from a module that reads the schema while it registers, sees the sections so far."""
        if self._loaded:
            return
        with self._lock:
            if self._loaded or self._loading:
                return
            self._loading = True
            try:
                for ep in sorted(entry_points(group=self._group), key=lambda e: e.name):
                    self._load_entry_point(ep)
            finally:
                self._loading = False
            self._loaded = True

    def _load_entry_point(self, ep: EntryPoint) -> None:
        if ep.name in self._sections:  # its module was imported (and registered) before
            return
        try:
            ep.load()
        except Exception as err:  # noqa: BLE001 - a broken plugin is a configuration error
            raise ConfigError(
                f"parameter section {ep.name!r} ({ep.value}) cannot be loaded: {err}"
            ) from err
        if ep.name not in self._sections:
            raise ConfigError(
                f"{ep.value} (entry point {ep.name!r} of {self._group}) did not register the "
                f"section {ep.name!r}"
            )

    def _ordered(self) -> list[str]:
        self._load()
        if self._names is None:
            self._names = sorted(self._sections, key=lambda s: (self._order[s], s))
        return self._names

    def __getitem__(self, name: str) -> dict[str, Param]:
        self._load()
        return self._sections[name]

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._sections

    def __iter__(self) -> Iterator[str]:
        return iter(self._ordered())

    def __len__(self) -> int:
        return len(self._ordered())

    def __repr__(self) -> str:
        return f"SectionRegistry({', '.join(self._ordered())})"


#: Every parameter of the stack and of the installed plugins: ``SCHEMA["controller"]["bsmc.k"]``.
SCHEMA = SectionRegistry()


def register_section(name: str, params: Sequence[Param], order: int = DRIVER_ORDER) -> None:
    """Add the section of a node to the schema, so that its parameters are declared, validated,
    written to parameter files and documented like every other.

    A driver plugin registers ``[*DRIVER_SAFETY, Param("period", ...), *its own]`` under its
    section name when its module is imported, and names that module in the entry-point group
    :data:`PARAMETER_GROUP` so that the schema has it before the driver is loaded. ``order``
    places the section in files and the reference: the stack's own sections use 10-50, drivers
    :data:`DRIVER_ORDER`; equal orders are listed by name.
    """
    SCHEMA.register(name, params, order)
