"""How tests/data/episode_v1.mcap was made: the synthetic episode of tests/test_episode.py
(format 1 wrote grasps as ``grasps_2d`` rows) plus a mask in the product's form
(``ranked_2d`` objects) and a ``put_back``, written by the format-1 recorder of commit
f7582be, the last before format 2:

    git worktree add --detach /tmp/wt-old f7582be
    cd /tmp/wt-old && PYTHONPATH=/tmp/wt-old python /work/main/tests/data/make_episode_v1.py \
        /work/main/tests/data/episode_v1.mcap

It imports the worktree's ``maple_agent`` and ``tests/test_episode.py``, so it runs only
against a format-1 checkout (it checks ``RECORDER_VERSION == 1``).
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, "tests")
from test_episode import META, run_synthetic_episode  # noqa: E402

from maple_agent.episode.recorder import RECORDER_VERSION, EpisodeRecorder  # noqa: E402

assert RECORDER_VERSION == 1
out = Path(sys.argv[1])
out.unlink(missing_ok=True)
with EpisodeRecorder(out, {**META, "episode_id": "ep-v1", "started_at": "2025-01-01T00:00:00+00:00"}) as recorder:
    run_synthetic_episode(recorder)
    # the product's form of a perception (skills/perception.grasps_json): ranked_2d rows as objects
    recorder.tool_call(
        5, "detect_grasp", {"observation_id": "obs-0", "query": "the blue box"}, 1, None, {"type": "object"}
    )
    mask = np.zeros((120, 160), np.float32)
    mask[58:82, 100:120] = 0.9
    row = {"rank": 0, "u": 110.0, "v": 70.0, "theta": 0.5, "width": 25.0, "height": 8.0, "quality": 0.8}
    grasps = {"query": "the blue box", "confidence": 0.9, "ranked_2d": [row], "grasps_6d": [], "source": "maplegrasp"}
    recorder.perception("mask-1", "overhead", mask, None, grasps)
    recorder.tool_result(5, "detect_grasp", {"ok": True, "mask_id": "mask-1"}, 0.02, {"type": "object"})
    recorder.tool_call(6, "put_back", {}, 1, None, {"type": "object"})
    recorder.tool_result(6, "put_back", {"ok": True}, 0.3, {"type": "object"})
print(out, out.stat().st_size)
