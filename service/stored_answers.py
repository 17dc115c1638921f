"""A session's stored answers (node id -> its answers, oldest first), read and written as JSON text.

Up to ``max_stored_answers`` answers ride in every state record, most of its bytes, yet a request
reads at most the one of its own node. So a state record's answers are kept as the JSON text they
were stored as and parsed only when one is asked for, and written back as that same text: only
the answers a request adds are encoded. The record's JSON is the same as a whole ``json.dumps``
gives (``SessionState.to_bytes``); a record of another shape is parsed whole.
"""

from __future__ import annotations

import json
import re
from collections import OrderedDict
from typing import Any, Iterator

ANSWERS_AT = b',"answers":['  # the record's key before the answers; none of the values before it holds a raw quote
PRICE_AFTER = b'],"price":'  # what follows them: the price and the version, numbers only
_ENTRY = re.compile(rb'\["([A-Za-z0-9_.:-]{1,128})",(\{.*\})\]', re.S)
_BETWEEN = re.compile(rb'\],(?=\[")')  # between two [node_id, {...}] pairs; no stored answer holds a list of strings


def _dumps(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":")).encode()


class StoredAnswers:
    """An OrderedDict's ``get`` / ``pop`` / ``[k] = v`` / ``popitem`` / ``items`` over entries that
    stay JSON text until read."""

    def __init__(self, items=()):
        self._entries: OrderedDict[str, Any] = OrderedDict(items)  # value: a dict, or its JSON text (bytes)

    @classmethod
    def of_text(cls, text: bytes) -> "StoredAnswers | None":
        """The entries of the answers' JSON array text (``[[id, {...}], ...]``); None when it does not
        split into such pairs."""
        inner = text[1:-1]
        if not inner:
            return cls()
        out = cls()
        for part in _BETWEEN.split(inner):
            m = _ENTRY.fullmatch(part if part.endswith(b"]") else part + b"]")
            if m is None:
                return None
            out._entries[m.group(1).decode()] = m.group(2)
        return out

    def _read(self, node_id: str, value):
        if isinstance(value, bytes):
            value = json.loads(value)
            self._entries[node_id] = value
        return value

    def get(self, node_id: str, default=None):
        value = self._entries.get(node_id)
        return default if value is None else self._read(node_id, value)

    def pop(self, node_id: str, default=None):
        value = self._entries.pop(node_id, None)
        return default if value is None else (json.loads(value) if isinstance(value, bytes) else value)

    def __setitem__(self, node_id: str, entry: dict) -> None:
        self._entries[node_id] = entry

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, node_id: str) -> bool:
        return node_id in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def popitem(self, last: bool = True):
        node_id, value = self._entries.popitem(last=last)
        return node_id, json.loads(value) if isinstance(value, bytes) else value

    def items(self):
        return [(k, self._read(k, v)) for k, v in list(self._entries.items())]

    def __eq__(self, other) -> bool:
        return list(self.items()) == list(other.items())

    def text(self) -> bytes:
        """The JSON array, each entry as it was stored or encoded now."""
        return b"[" + b",".join(b"[" + _dumps(k) + b"," + (v if isinstance(v, bytes) else _dumps(v)) + b"]"
                                for k, v in self._entries.items()) + b"]"


def split_record(blob: bytes) -> tuple[dict[str, Any], StoredAnswers] | None:
    """A state record's fields but the answers (parsed), and its answers (as text); None for a record
    not laid out as ``SessionState.to_bytes`` writes it."""
    start, end = blob.find(ANSWERS_AT), blob.rfind(PRICE_AFTER)
    if start < 0 or end < start:
        return None
    answers = StoredAnswers.of_text(blob[start + len(ANSWERS_AT) - 1:end + 1])
    if answers is None:
        return None
    fields = json.loads(blob[:start] + b"," + blob[end + 2:])
    return fields, answers
