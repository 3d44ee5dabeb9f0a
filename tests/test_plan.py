"""Planning an edit: the MHVs of a key segment, built or read from the cache."""
from __future__ import annotations

import re
import warnings

import pytest

from mhvcsp.cache import Cache
from mhvcsp.volumes.mhv import NonIntervalWarning
from mhvcsp.plan import key_volumes, plan_edit

from scenes import write_reach_scene


def _turning_back_script(tmp_path):
    """The reach scene with key 0 running on past the reach: the hand comes back."""
    script = write_reach_scene(tmp_path, keys=((6, 14), (20, 28)))
    text = script.read_text().replace("A = [6, 14]\nB = [6, 14]", "A = [6, 18]\nB = [6, 18]")
    script.write_text(text)
    return script


def test_motion_turning_back_warns_once_per_actor_naming_the_key(tmp_path):
    plan = plan_edit(_turning_back_script(tmp_path / "scene"))
    cache = Cache(tmp_path / "cache")
    for _ in range(2):   # built, then read from the cache: the same warning
        with pytest.warns(NonIntervalWarning) as record:
            vol = key_volumes(plan, 0, "A", cache=cache)
        messages = [str(w.message) for w in record if w.category is NonIntervalWarning]
        assert len(messages) == 1, messages
        assert re.match(r"key 'reach0', actor A: [\d.]+ % of its hand voxels \(\d+ of \d+\) are "
                        r"occupied in more than one interval", messages[0])
        assert "body" not in messages[0]   # the body walks one way: no warning for it
        # both causes and the fix of each, on one line
        assert "\n" not in messages[0]
        for words in ("not one-directional", "split the key segment", "flickers",
                      "e_t = ", "tolerance.frames"):
            assert words in messages[0], (words, messages[0])
        assert vol.parts["hand"].non_interval > 0 and vol.parts["body"].non_interval == 0


def test_one_directional_key_does_not_warn(tmp_path):
    plan = plan_edit(write_reach_scene(tmp_path / "scene"))
    with warnings.catch_warnings():
        warnings.simplefilter("error", NonIntervalWarning)
        key_volumes(plan, 0, "B")
