"""The demo's ``results.json`` while it is being built, and the JSON pointers that quote it.

Every number a report table shows carries the JSON pointer of the value it was formatted from
(see :mod:`shapegen.report.html`). The pointers used to be written by hand next to each table
(``f"/steps/emulation/single/{case.replace('/', '~1')}"``), so a renamed key or a case name
with a ``~`` silently pointed at nothing. Here a :class:`View` is a place in the document: a
step records its values into it and asks it for the table cell, ``view.num("rows", 3,
"length_m", fmt="g")``, so the cell's value is the recorded one and its pointer is made from
the same keys that stored it (RFC 6901 escaping included).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from shapegen.report.html import Num


def jsonable(x: Any) -> Any:
    """numpy scalars/arrays → Python; non-finite floats → None (JSON has no NaN)."""
    if isinstance(x, View):
        return jsonable(x.data)
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def escape(key: Any) -> str:
    """One reference token of a JSON pointer (RFC 6901: ``~`` → ``~0``, ``/`` → ``~1``)."""
    return str(key).replace("~", "~0").replace("/", "~1")


_MISSING = object()


class View:
    """A JSON object (or array) of the results document, known by its pointer.

    ``data`` is the container itself, not a copy: what a step stores through the view (or into
    ``data`` directly) is what ``results.json`` will hold.
    """

    def __init__(self, data: dict | list, pointer: str = ""):
        self.data = data
        self.pointer = pointer

    # The dict face, so a step fills its view as it would fill a dict.
    def __getitem__(self, key):
        return self.data[key]

    def __setitem__(self, key, value) -> None:
        self.data[key] = value

    def __contains__(self, key) -> bool:
        return key in self.data

    def get(self, key, default=None):
        return self.data.get(key, default)

    def pointer_to(self, *keys) -> str:
        return self.pointer + "".join(f"/{escape(k)}" for k in keys)

    def _lookup(self, keys) -> Any:
        node = self.data
        for k in keys:
            if isinstance(node, View):
                node = node.data
            try:
                node = node[k]
            except (KeyError, IndexError, TypeError):
                return _MISSING
        return node.data if isinstance(node, View) else node

    def at(self, *keys) -> "View":
        """The view of a container already recorded below this one."""
        node = self._lookup(keys)
        if not isinstance(node, (dict, list)):
            raise KeyError(f"{self.pointer_to(*keys)} is not an object or array of the results")
        return View(node, self.pointer_to(*keys))

    def put(self, key, value: dict | list) -> "View":
        """Record the container ``value`` at ``key`` and return its view."""
        self.data[key] = value
        return View(value, self.pointer_to(key))

    def pending(self, key, value: dict | list) -> "View":
        """The view ``value`` will have once recorded at ``key`` (by :meth:`put`, when the part
        that fills it has succeeded: a study that stops half-way leaves no partial numbers)."""
        return View(value, self.pointer_to(key))

    def num(self, *keys, fmt: str = ".4g") -> Num:
        """The table cell of the recorded value at ``keys``: its value, ``fmt`` and pointer.

        A value that was never recorded is shown as missing (an em dash) with no pointer: a
        pointer must always resolve in results.json.
        """
        value = self._lookup(keys)
        if value is _MISSING:
            return Num(None, fmt)
        return Num(value, fmt, self.pointer_to(*keys))


class Results:
    """The whole ``results.json`` of one demo run (see :func:`Results.step` for a step's part)."""

    def __init__(self, header: dict):
        self.doc: dict = {**header, "steps": {}, "files": [], "timing_s": {}}
        self.root = View(self.doc)

    @property
    def files(self) -> list:
        return self.doc["files"]

    def add_files(self, *rel: str) -> None:
        self.doc["files"].extend(rel)

    def time(self, key: str, seconds: float) -> None:
        # Wall-clock figures live in timing_s only: the rest of results.json must not change
        # from run to run.
        self.doc["timing_s"][key] = round(seconds, 3)

    def step(self, key: str) -> View:
        """A fresh, detached view for step ``key``; :meth:`record_step` attaches it."""
        return View({}, f"/steps/{escape(key)}")

    def record_step(self, key: str, status: str, data: dict | None = None) -> None:
        """The step's part of the document, its status first (a failed step's partial data is
        dropped: no number stands in for one that was not computed)."""
        self.doc["steps"][key] = jsonable({"status": status, **(data or {})})

    def status(self, key: str) -> str | None:
        return self.doc["steps"].get(key, {}).get("status")

    def to_json(self) -> dict:
        return jsonable(self.doc)
