"""How a Gymnasium user reaches the environments: in a fresh interpreter, with nothing imported but
gymnasium; through the `gymnasium.envs` entry point; with no arguments at all (a small generated
home and the shipped bundle, built fast once cached); and a one-line error without the photos."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

IDS = {"scenepolicy/NodeLabelling-v0": "scenepolicy.training.paper.gym_env:make_env",
       "scenepolicy/LookAround-v0": "scenepolicy.training.gated.lookaround_gym:make_lookaround_env"}


def _fresh(code: str, env: dict | None = None, timeout: float = 300) -> str:
    """Run ``code`` in a new interpreter; its stdout (the test fails with its stderr if it fails)."""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, **(env or {})})
    assert run.returncode == 0, run.stderr[-3000:]
    return run.stdout.strip()


def test_entry_point_registers_both_environments():
    # what Gymnasium 0.26-0.29 do on `import gymnasium`: call every `gymnasium.envs` entry point
    code = ("from importlib.metadata import entry_points; import json, sys, gymnasium\n"
            "eps = [e for e in entry_points(group='gymnasium.envs') if e.value.startswith('scenepolicy.')]\n"
            "assert 'scenepolicy.training' not in sys.modules\n"
            "[e.load()() for e in eps]\n"
            "print(json.dumps({'names': [e.name for e in eps], 'ids': {i: gymnasium.spec(i).entry_point "
            "for i in gymnasium.registry if i.startswith('scenepolicy/')}}))")
    out = json.loads(_fresh(code))
    assert out["names"] == ["__root__"]  # the root namespace: the ids carry their own `scenepolicy/`
    assert out["ids"] == IDS


@pytest.fixture(scope="module")
def tiny_home(tmp_path_factory):
    from avd_fixture import write_small_homes

    return write_small_homes(tmp_path_factory.mktemp("gym-make") / "homes", (31,))


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_make_after_importing_gymnasium_alone(env_id, tiny_home, gated_bundle, tmp_path):
    code = ("import json, sys, gymnasium as gym\n"
            f"env = gym.make('scenepolicy.training:{env_id}', homes={str(tiny_home)!r}, bundle={str(gated_bundle)!r}, "
            f"cache={str(tmp_path)!r})\n"
            "obs, info = env.reset(seed=0)\n"
            "obs, r, term, trunc, info = env.step(2)\n"
            "print(json.dumps({'spec': env.spec.id, 'contains': bool(env.observation_space.contains(obs)), "
            "'reward': float(r)}))")
    out = json.loads(_fresh(code))
    assert out["spec"] == env_id and out["contains"]


@pytest.mark.parametrize("env_id", sorted(IDS))
def test_without_photos_the_error_names_make_places5(env_id, tmp_path):
    code = ("import gymnasium as gym\n"
            "from scenepolicy.errors import UserError\n"
            "try:\n"
            f"    gym.make('scenepolicy.training:{env_id}')\n"
            "except UserError as e:\n"
            "    print(str(e))\n")
    out = _fresh(code, env={"PLACES5": str(tmp_path / "no-photos"), "SCENEPOLICY_CACHE": str(tmp_path / "cache")})
    assert "\n" not in out and "no places5 photos at" in out and "make places5" in out


def _photos() -> Path:
    from scenepolicy.data.places import require_places
    from scenepolicy.errors import UserError

    try:
        return require_places("val")
    except UserError as e:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI is set and the photos are missing: {e}")
        pytest.skip(f"the no-argument environments render a home from the photos: {e}")


@pytest.mark.slow
def test_no_arguments_on_the_cached_home_and_the_shipped_bundle():
    """scripts/gym_make_time.py: call 1 renders the home and runs the shipped models on its views
    when cache/ lacks them (once per clone), and every later `gym.make` of either id, each in a new
    interpreter that imported gymnasium alone, reads them back in 5 s or less."""
    _photos()
    script = Path(__file__).resolve().parents[1] / "scripts" / "gym_make_time.py"
    run = subprocess.run([sys.executable, str(script), "--later", "1"], capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr[-3000:]
    lines = run.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == [f"{i} call {n}" for i in sorted(IDS) for n in (1, 2)]
