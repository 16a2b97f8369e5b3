"""Episodes in one process: the soak benchmark's figures and files, and a finished Toolbox let go."""

import gc
import json
import weakref

from maple_agent.bench import soak
from maple_agent.skills.toolbox import Toolbox


def test_a_short_soak_reports_its_figures_writes_its_files_and_holds_its_descriptors(tmp_path):
    figures = soak.run(episodes=4, out_dir=tmp_path, progress=False)
    assert figures["benchmark"] == "soak" and figures["episodes"] == 4 and figures["baseline_episode"] == 2
    assert (figures["rss_mib_end"] > 0 and figures["rss_mib_baseline"] > 0
            and isinstance(figures["rss_growth_pct"], float))
    written = json.loads((tmp_path / "soak.json").read_text())
    assert written["figures"] == figures and [s["episode"] for s in written["samples"]] == [1, 2, 3, 4]
    # no descriptor kept per episode
    assert {s["fds"] for s in written["samples"]} == {figures["fds_first"]} == {figures["fds_last"]}
    assert "fds first → last" in (tmp_path / "soak.md").read_text() and (tmp_path / "soak.png").is_file()


def test_a_closed_toolbox_and_its_episode_data_go_without_the_cyclic_collector(world, tmp_path):
    world.reset(seed=3, n_objects=3)
    toolbox = Toolbox(world, log_dir=tmp_path)
    toolbox.call("observe", {})
    toolbox.log("info", "callbacks still reach a live toolbox")
    toolbox.close()
    gone = [weakref.ref(o) for o in (toolbox, toolbox.store, toolbox.context, toolbox.motions)]
    gc.disable()  # reference counting alone: a long-lived process may not run a full collection for many episodes
    try:
        del toolbox
        assert [ref() for ref in gone] == [None] * len(gone)
    finally:
        gc.enable()


def test_a_failed_plan_leaves_no_cycle_holding_its_toolbox(world, tmp_path):
    # A failed step is raised up the runner's frames; a frame holding the failure it raised
    # made a cycle (failure → traceback → frame → failure) that kept the whole episode.
    from maple_agent.agent.runner import Runner

    world.reset(seed=3, n_objects=3)
    toolbox = Toolbox(world, log_dir=tmp_path)
    plan = {"name": "fails",
            "steps": [{"tool": "observe"}, {"tool": "execute_grasp", "args": {"grasp_id": "grasp-none-1"}}]}
    gc.disable()
    try:
        summary = Runner(toolbox).run(plan)
        assert summary.outcome == "failed" and summary.error["tool"] == "execute_grasp"
        toolbox.close()
        gone = [weakref.ref(o) for o in (toolbox, toolbox.store, toolbox.context)]
        del toolbox
        assert [ref() for ref in gone] == [None] * len(gone)
    finally:
        gc.enable()
