"""The ``sample_annotation`` table as columns: ~1.2 M boxes of the real nuScenes in ~0.3 GB instead of ~2.3 GB of
Python dicts, and whole samples' boxes gathered with numpy.

Rows are the good records in file order (a record that fails its kind check is set aside by the loader).
References are resolved to row numbers of the tables they point to: ``sample`` → ``records["sample"]``,
``instance`` → ``records["instance"]``, ``attribute`` → ``records["attribute"]`` and ``prev`` / ``next`` → this
table (``NONE`` for "" or no attribute, ``BROKEN`` for a token that names no good record). Frames as stored:
``translation_m`` box centre in the global frame (metres), ``rotation_wxyz`` box → global, ``size_wlh_m``.

A row whose values cannot be used (a translation, size or rotation that is not finite numbers, more than one
attribute, an unknown visibility, a negative point count, a broken reference) keeps its first problem in
``problems``; whoever reads the row (``problem_of``) raises it, so that a sample whose boxes read it is skipped
(``--skip-bad``) or stops the run, never converted without it.
"""
from __future__ import annotations

import sys
from itertools import repeat
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from operator import itemgetter
from pathlib import Path

import msgspec
import numpy as np

from genad_data.classes import VISIBILITY_LEVELS
from genad_data.nuscenes.errors import DatasetError
from genad_data.nuscenes.fields import field_problem, quaternion_problem, vector_column, vector_problem

NONE, BROKEN = -1, -2
_VISIBILITY_OF_LEVEL: dict[str, int] = {level: int(token) for token, (level, _) in VISIBILITY_LEVELS.items()}
_VECTORS = (("translation", 3, False), ("size", 3, False), ("rotation", 4, True))


class AnnotationTable(Sequence):
    """The good ``sample_annotation`` records as columns; ``table[i]`` / ``get(token)`` rebuild a record dict."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.tokens: list[str] = []
        self.row_of: dict[str, int] = {}
        self.problems: dict[int, str] = {}
        self._cols: dict[str, list] = {name: [] for name in (
            "sample_token", "instance_token", "visibility_token", "attribute_tokens", "prev", "next",
            "num_lidar_pts", "num_radar_pts", "translation", "size", "rotation")}
        self._raw: dict[tuple[int, str], object] = {}     # values that the columns cannot hold, for record dicts

    # ------------------------------------------------------------------ building
    def add(self, records: list, positions: Sequence[int], getter: Callable = itemgetter) -> None:
        """Append kind-checked records; ``positions``: their indexes in the file (for messages); ``getter``:
        field name → a function that reads that field of a record (``itemgetter`` for dicts, ``attrgetter``
        for the structs of ``record_structs``)."""
        base = len(self.tokens)
        new = dict(zip(map(getter("token"), records), range(base, base + len(records))))
        if not self.row_of.keys().isdisjoint(new):         # a token of an earlier block again
            token = getter("token")
            i = next(i for i, r in enumerate(records) if token(r) in self.row_of)
            raise DatasetError(f"{self.path}: record {token(records[i])!r}: field 'token' is not unique (record "
                               f"{positions[i]} repeats it)")
        self.row_of.update(new)
        self.tokens.extend(map(getter("token"), records))
        cols = self._cols
        for name in ("sample_token", "instance_token", "visibility_token"):
            cols[name].extend(map(sys.intern, map(getter(name), records)))
        for name in ("prev", "next", "attribute_tokens", "num_lidar_pts", "num_radar_pts"):
            cols[name].extend(map(getter(name), records))
        for name, n, quaternion in _VECTORS:
            values, ok = vector_column(list(map(getter(name), records)), n, quaternion)
            cols[name].append(values)
            for i in np.flatnonzero(~ok):
                rec = _as_dict(records[i])
                self._raw[(base + i, name)] = rec[name]
                self._problem(base + i, quaternion_problem(self.path, rec, name) if quaternion
                              else vector_problem(self.path, rec, name, n))

    @classmethod
    def concat(cls, parts: list["AnnotationTable"]) -> "AnnotationTable":
        """The tables built (``add``, not yet ``finish``) from consecutive parts of one file, as one table."""
        out = cls(parts[0].path)
        for part in parts:
            base = len(out.tokens)
            new = part.row_of if not base else {t: r + base for t, r in part.row_of.items()}
            if not out.row_of.keys().isdisjoint(new):
                token = next(t for t in part.tokens if t in out.row_of)
                raise DatasetError(f"{out.path}: record {token!r}: field 'token' is not unique")
            out.row_of.update(new)
            out.tokens.extend(part.tokens)
            out.problems.update({r + base: m for r, m in part.problems.items()})
            out._raw.update({(r + base, f): v for (r, f), v in part._raw.items()})
            for name, values in part._cols.items():
                out._cols[name].extend(values)
        return out

    def finish(self, sample_row: Mapping[str, int], instance_row: Mapping[str, int],
               attribute_row: Mapping[str, int], visibility_level: Mapping[str, str],
               missing: Callable[[str, str], str]) -> None:
        """Resolve the references (row numbers of the other tables' records) and check the values read per box.
        ``visibility_level``: visibility token → level name; ``missing(table, token)``: the problem of a
        reference to a token that ``table`` has no good record of."""
        cols = self._cols
        n = len(self.tokens)
        self.sample = _rows(cols["sample_token"], sample_row)
        self.instance = _rows(cols["instance_token"], instance_row)
        for name in ("prev", "next"):
            rows = _rows(cols[name], self.row_of, empty_is_none=True)
            setattr(self, name, rows)
            for i in np.flatnonzero(rows == BROKEN):
                token = cols[name][i]
                self._raw[(int(i), name)] = token
                self._problem(int(i), missing("sample_annotation", token))
            cols[name] = None
        for name, table in (("sample", "sample"), ("instance", "instance")):
            for i in np.flatnonzero(getattr(self, name) == BROKEN):
                self._problem(int(i), missing(table, cols[f"{name}_token"][i]))
        self.attribute = np.full(n, NONE, dtype=np.int32)
        lengths = np.fromiter(map(len, cols["attribute_tokens"]), dtype=np.int64, count=n)
        for i in np.flatnonzero(lengths).tolist():
            tokens = cols["attribute_tokens"][i]
            row = attribute_row.get(tokens[0], BROKEN) if len(tokens) == 1 else BROKEN
            self.attribute[i] = row
            if row == BROKEN:
                self._raw[(i, "attribute_tokens")] = tokens
                rec = {"token": self.tokens[i]}
                self._problem(i, field_problem(self.path, rec, "attribute_tokens",
                                               f"has {len(tokens)} attributes, at most one is supported")
                              if len(tokens) > 1 else missing("attribute", tokens[0]))
        cols["attribute_tokens"] = None
        self.visibility = np.zeros(n, dtype=np.int8)
        level_of_token = {t: int(t) for t in VISIBILITY_LEVELS}
        level_of_token.update({t: _VISIBILITY_OF_LEVEL[lv] for t, lv in visibility_level.items()
                               if t not in level_of_token and lv in _VISIBILITY_OF_LEVEL})
        self.visibility[:] = np.fromiter(map(level_of_token.get, cols["visibility_token"], repeat(0)), dtype=np.int64,
                                         count=n)
        for i in np.flatnonzero(self.visibility == 0):
            self._problem(int(i), field_problem(self.path, {"token": self.tokens[i]}, "visibility_token",
                                                f"must name a visibility level 1..4, got "
                                                f"{cols['visibility_token'][i]!r}"))
        for name in ("num_lidar_pts", "num_radar_pts"):
            values = np.array(cols[name], dtype=np.int64) if n else np.zeros(0, dtype=np.int64)
            setattr(self, name, values)
            for i in np.flatnonzero(values < 0):
                self._problem(int(i), field_problem(self.path, {"token": self.tokens[i]}, name,
                                                    f"must be a non-negative integer, got {int(values[i])}"))
            cols[name] = None
        self.translation_m, self.size_wlh_m, self.rotation_wxyz = (
            np.concatenate(cols[name]) if cols[name] else np.zeros((0, size)) for name, size, _ in _VECTORS)
        for name, _, _ in _VECTORS:
            cols[name] = None
        self.visibility_token = cols.pop("visibility_token")
        self.sample_token = cols.pop("sample_token")
        self.instance_token = cols.pop("instance_token")
        # rows of each sample in file order: rows_of_sample(s) = by_sample[start[s]:start[s + 1]]
        valid = self.sample >= 0
        self.by_sample = np.flatnonzero(valid)[np.argsort(self.sample[valid], kind="stable")].astype(np.int64)
        counts = np.bincount(self.sample[valid], minlength=len(sample_row))
        self._start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.has_problem = np.zeros(n, dtype=bool)
        self.has_problem[list(self.problems)] = True

    def first_dangling(self, visibility_tokens: Collection[str]) -> str | None:
        """The first reference to a missing record (strict load: nothing was set aside), as a message."""
        firsts = []
        for name, target in (("sample", "sample"), ("instance", "instance"), ("prev", "sample_annotation"),
                             ("next", "sample_annotation"), ("attribute", "attribute")):
            rows = np.flatnonzero(getattr(self, name) == BROKEN)
            if name == "attribute":
                rows = [i for i in rows if len(self._raw[(int(i), "attribute_tokens")]) == 1]
            if len(rows):
                i = int(rows[0])
                value = (self._raw[(i, "attribute_tokens")][0] if name == "attribute" else
                         self._raw[(i, name)] if name in ("prev", "next") else getattr(self, f"{name}_token")[i])
                firsts.append((i, name if name in ("prev", "next") else f"{name}_token" if name != "attribute"
                               else "attribute_tokens", target, value))
        unknown = [i for i, t in enumerate(self.visibility_token) if t not in visibility_tokens]
        if unknown:
            firsts.append((unknown[0], "visibility_token", "visibility", self.visibility_token[unknown[0]]))
        if not firsts:
            return None
        i, fld, target, value = min(firsts)
        return (f"{self.path}: record {self.tokens[i]} field {fld!r} refers to missing {target} {value!r}")

    def __getstate__(self) -> dict:
        """Sent between processes without the token index (rebuilt) and with its millions of small strings
        joined into a few long ones (they pickle far faster), where no string holds the separator."""
        state = dict(self.__dict__)
        del state["row_of"]
        state["tokens"] = _joined(self.tokens)
        cols = state.get("_cols")
        if cols is not None and cols.get("prev") is not None:          # built, not yet finished
            cols = state["_cols"] = dict(cols)
            cols["prev"], cols["next"] = _joined(cols["prev"]), _joined(cols["next"])
            attributes = cols["attribute_tokens"]
            lengths = np.fromiter(map(len, attributes), dtype=np.int64, count=len(attributes))
            singles = [a[0] if len(a) == 1 else "" for a in attributes]
            others = {int(i): attributes[i] for i in np.flatnonzero(lengths > 1)}
            cols["attribute_tokens"] = (_joined(singles), lengths, others)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.tokens = _split(self.tokens)
        cols = getattr(self, "_cols", None)
        if cols is not None and cols.get("prev") is not None:
            cols["prev"], cols["next"] = _split(cols["prev"]), _split(cols["next"])
            if isinstance(cols["attribute_tokens"], tuple):
                singles, lengths, others = cols["attribute_tokens"]
                singles = _split(singles)
                cols["attribute_tokens"] = [others[i] if n > 1 else ([singles[i]] if n else [])
                                            for i, n in enumerate(lengths.tolist())]
        self.row_of = dict(zip(self.tokens, range(len(self.tokens))))

    def _problem(self, row: int, message: str) -> None:
        self.problems.setdefault(row, message)

    # ------------------------------------------------------------------ reading
    def rows_of_sample(self, sample_row: int) -> np.ndarray:
        """Rows of the sample's annotations, in file order."""
        return self.by_sample[self._start[sample_row]:self._start[sample_row + 1]]

    def raise_first_problem(self, rows: np.ndarray) -> None:
        """Raise the problem of the first row of ``rows`` that has one (``DatasetError``)."""
        bad = rows[self.has_problem[rows]]
        if bad.size:
            more = f" (and {bad.size - 1} more bad annotations read by this sample)" if bad.size > 1 else ""
            raise DatasetError(self.problems[int(bad[0])] + more)

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, i: int) -> dict:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        raw = self._raw

        def link(name: str) -> str:
            row = int(getattr(self, name)[i])
            return raw[(i, name)] if row == BROKEN else ("" if row == NONE else self.tokens[row])

        def vector(name: str, values: np.ndarray) -> object:
            return raw[(i, name)] if (i, name) in raw else values[i].tolist()

        attribute = int(self.attribute[i])
        return {"token": self.tokens[i], "sample_token": self.sample_token[i],
                "instance_token": self.instance_token[i], "visibility_token": self.visibility_token[i],
                "attribute_tokens": raw.get((i, "attribute_tokens"), [] if attribute == NONE else
                                            [self._attribute_tokens[attribute]]),
                "translation": vector("translation", self.translation_m), "size": vector("size", self.size_wlh_m),
                "rotation": vector("rotation", self.rotation_wxyz), "prev": link("prev"), "next": link("next"),
                "num_lidar_pts": int(self.num_lidar_pts[i]), "num_radar_pts": int(self.num_radar_pts[i])}

    def __iter__(self) -> Iterator[dict]:
        return (self[i] for i in range(len(self)))

    def set_attribute_tokens(self, tokens: list[str]) -> None:
        """The tokens of ``records["attribute"]`` in order (to rebuild ``attribute_tokens``)."""
        self._attribute_tokens = tokens

    def index(self) -> "AnnotationIndex":
        return AnnotationIndex(self)


class AnnotationIndex(Mapping):
    """token → record dict of an ``AnnotationTable`` (built on access)."""

    def __init__(self, table: AnnotationTable):
        self._table = table

    def __getitem__(self, token: str) -> dict:
        return self._table[self._table.row_of[token]]

    def __contains__(self, token: object) -> bool:
        return token in self._table.row_of

    def __iter__(self) -> Iterator[str]:
        return iter(self._table.tokens)

    def __len__(self) -> int:
        return len(self._table)


_SEPARATOR = "\0"


def _joined(strings: list) -> "tuple[str, int] | list":
    """A list of strings as (one string, count) when none holds the separator; else the list itself."""
    if not isinstance(strings, list):
        return strings
    text = _SEPARATOR.join(strings)
    return (text, len(strings)) if text.count(_SEPARATOR) == max(len(strings) - 1, 0) else strings


def _split(packed: "tuple[str, int] | list") -> list:
    if isinstance(packed, tuple):
        text, count = packed
        return text.split(_SEPARATOR) if count else []
    return packed


def _as_dict(record) -> dict:
    return record if isinstance(record, dict) else msgspec.structs.asdict(record)


def _rows(tokens: list, row_of: dict[str, int], empty_is_none: bool = False) -> np.ndarray:
    """Row numbers of ``tokens`` in ``row_of`` (BROKEN where missing; NONE for "" when ``empty_is_none``)."""
    had_empty = "" in row_of
    if empty_is_none and not had_empty:
        row_of[""] = NONE                       # (taken out again below; a token is never "")
    try:
        rows = np.fromiter(map(row_of.get, tokens, repeat(BROKEN)), dtype=np.int64, count=len(tokens))
    finally:
        if empty_is_none and not had_empty:
            del row_of[""]
    return rows.astype(np.int32)
