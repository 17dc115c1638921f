"""The state record's stored answers, kept as JSON text (service/stored_answers.py): the record
written is the JSON a whole json.dumps gives, and an answer is parsed only when read."""

from __future__ import annotations

import json
from pathlib import Path

from scenepolicy.service.state import SessionState
from scenepolicy.service.stored_answers import StoredAnswers, split_record

FIXTURES = Path(__file__).parent / "fixtures"


def _states() -> list[bytes]:
    return [s["state"].encode() for s in json.loads((FIXTURES / "sessions_v1.json").read_text())["sessions"].values()]


def _whole(state: SessionState) -> bytes:
    return json.dumps({**state.to_dict(), "v": 1}, separators=(",", ":")).encode()


def test_a_record_is_written_back_byte_for_byte_and_as_json_dumps_writes_it():
    for blob in _states():
        assert split_record(blob) is not None
        state = SessionState.from_bytes(blob)
        assert state.to_bytes() == blob
        assert SessionState.from_bytes(blob).to_bytes() == _whole(SessionState.from_bytes(blob))


def test_answers_stay_text_until_read_and_a_new_one_is_encoded():
    blob = _states()[0]
    state = SessionState.from_bytes(blob)
    first = next(iter(state.answers))
    assert all(isinstance(v, bytes) for v in state.answers._entries.values())
    entry = state.answers.pop(first)
    assert isinstance(entry, dict) and "initial" in entry
    state.answers["new"] = {"initial": {"sha": "x", "response": {"node_id": "new", "q": [0.1, 2.5e-07]}}}
    state.answers.popitem(last=False)
    again = SessionState.from_bytes(state.to_bytes())
    assert state.to_bytes() == _whole(state)
    assert again.answers.get("new") == state.answers.get("new") and first not in again.answers
    assert len(again.answers) == len(state.answers)


def test_a_record_of_another_layout_is_parsed_whole():
    blob = _states()[0]
    spaced = json.dumps(json.loads(blob), indent=1).encode()  # no `,"answers":[` anywhere
    assert split_record(spaced) is None
    assert SessionState.from_bytes(spaced).to_bytes() == blob
    assert StoredAnswers.of_text(b'[["n1",{"a":1}],["bad id",{}]]') is None
