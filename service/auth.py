"""Optional API keys. Off unless ``--api-key`` / ``SCENEPOLICY_API_KEYS`` or ``--keys-file`` is
given (the default is fine on loopback; on an edge box reachable from a network, set keys).

A key is sent as ``Authorization: Bearer <key>`` or ``X-API-Key: <key>``. Keys from
``--api-key`` may use every robot id; a keys file maps each key to the robot ids it may use
(``fnmatch`` patterns allowed) or ``"*"``::

    {"k-3f9a...": ["robot-1", "robot-2"], "k-lab...": ["lab-*"], "k-admin...": "*"}

No key or an unknown key -> 401 ``unauthorized``; a known key for another robot -> 403 ``forbidden``.
"""

from __future__ import annotations

import fnmatch
import hmac
import json
from pathlib import Path

from scenepolicy.errors import UserError
from scenepolicy.service.schemas import ApiError


class KeysFileError(UserError):
    pass


def load_keys_file(path: Path) -> dict[str, list[str]]:
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise KeysFileError(f"{path}: keys file not found") from None
    except (OSError, json.JSONDecodeError) as e:
        raise KeysFileError(f"{path}: keys file unreadable ({e})") from None
    if not isinstance(raw, dict):
        raise KeysFileError(f"{path}: keys file must be a JSON object {{key: [robot ids] | '*'}}")
    out: dict[str, list[str]] = {}
    for key, robots in raw.items():
        if not isinstance(key, str) or len(key) < 8:
            raise KeysFileError(f"{path}: key {str(key)[:4]!r}... too short (at least 8 characters)")
        if robots == "*":
            robots = ["*"]
        if not isinstance(robots, list) or not all(isinstance(r, str) for r in robots):
            raise KeysFileError(f"{path}: the value of a key must be a list of robot ids or '*'")
        out[key] = robots
    return out


class Grant(list):
    """The robot patterns a key allows, and ``owner``: a short id of the key (never the key), by
    which the store counts the sessions each key holds."""

    owner: str = "-"


class Auth:
    def __init__(self, api_keys: list[str] | None = None, keys: dict[str, list[str]] | None = None):
        self.keys: dict[str, list[str]] = {k: ["*"] for k in (api_keys or [])}
        for k, robots in (keys or {}).items():
            self.keys.setdefault(k, []).extend(robots)

    @property
    def enabled(self) -> bool:
        return bool(self.keys)

    @staticmethod
    def key_from(headers) -> str | None:
        auth = headers.get("authorization")
        if auth and auth.lower().startswith("bearer "):
            return auth[7:].strip()
        return headers.get("x-api-key")

    def authenticate(self, headers) -> list[str] | None:
        """The robot patterns the request's key allows; None when auth is off."""
        if not self.enabled:
            return None
        key = self.key_from(headers)
        if key:
            found = None
            for k, robots in self.keys.items():  # compare every key in constant time
                if hmac.compare_digest(k.encode(), key.encode()):
                    found = robots
            if found is not None:
                from scenepolicy.service.store import owner_of_key

                grant = Grant(found)
                grant.owner = owner_of_key(key)
                return grant
        raise ApiError("unauthorized", "missing or unknown API key", headers={"WWW-Authenticate": "Bearer"})

    @staticmethod
    def authorise(allowed: list[str] | None, robot_id: str) -> None:
        if allowed is None:
            return
        if not any(p == "*" or p == robot_id or fnmatch.fnmatchcase(robot_id, p) for p in allowed):
            raise ApiError("forbidden", f"this API key may not use robot {robot_id}")
