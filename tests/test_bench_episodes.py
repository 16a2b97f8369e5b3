"""The episodes benchmark on the real simulator and the shipped model: a few trials, its files."""

import json

from maple_agent.bench import episodes
from maple_agent.data.expressions import UNSEEN_COLOUR_WORDS


def test_unseen_colour_trials_name_colours_the_network_never_read_and_get_their_own_rows(tmp_path):
    figures = episodes.run(split="seen", clutter="single", trials=2, variant="cascade", out_dir=tmp_path,
                           unseen_colours=True,
                           with_episodes=True)
    assert figures["colour_words"] == "unseen" and figures["trials"] + figures["skipped"] == 2
    for episode in figures["episodes"]:
        if "skipped" in episode:
            continue
        words = set(episode["query"].lower().replace(".", " ").split())
        assert words & set(UNSEEN_COLOUR_WORDS.values()) and not words & set(UNSEEN_COLOUR_WORDS)
    written = json.loads((tmp_path / "episodes_cascade_seen_single_unseen-colours.json").read_text())
    assert written["figures"]["success_rate"] == figures["success_rate"]
    plain = episodes.run(split="seen", clutter="single", trials=1, variant="cascade", out_dir=tmp_path)
    assert plain["colour_words"] == "as generated"
    table = (tmp_path / "episodes.md").read_text()
    assert table.count("| The plan as shipped (fallbacks) + closed-loop retries |") == 2  # one row per table
    assert "never read" in table and (tmp_path / "episodes.png").is_file()
