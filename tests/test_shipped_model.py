"""The shipped MapleGrasp checkpoint, evaluated for real on freshly generated scenes."""

import pytest

from maple_agent.bench import latency
from maple_agent.data.refgrasp_sim import RefGraspShards, generate
from maple_agent.errors import ToolInputError
from maple_agent.perception.detector import MapleDetector
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.training.evaluate import evaluate_shards

# On this fixed set (96 samples, seed 7, said in the training phrasing) the shipped model (the
# MiniLM stage) measures Top-1 0.688 / mask IoU 0.641 on test-seen, and 0.375 / 0.454 on
# val-unseen (held-out types a unit test may read; 96 samples move by ±4 points). The floors sit
# a little below, so the test catches a broken checkpoint, loader or pipeline, not noise. The
# network never saw the held-out types: ensembling, not the network, is meant to carry those.
TOP1_FLOOR = {"test-seen": 0.58, "val-unseen": 0.28}
MASK_IOU_FLOOR = {"test-seen": 0.55, "val-unseen": 0.36}
ENSEMBLE_TOP1_FLOOR = 0.72  # val-unseen with the shipped ensembling: measured 0.833


@pytest.fixture(scope="module")
def detector():
    path = checkpoint.shipped_checkpoint()
    assert path.is_file(), f"the shipped checkpoint is missing at {path}"
    assert path.stat().st_size <= 25 * 2**20
    assert path.with_suffix(".md").is_file(), "the shipped checkpoint needs its model card"
    return MapleDetector(path)


@pytest.fixture(scope="module")
def fixed_set(tmp_path_factory):
    """The fixed test set of a split, generated once per module."""
    made = {}

    def of(split: str) -> RefGraspShards:
        if split not in made:
            folder = tmp_path_factory.mktemp(split)
            generate(split, 96, folder, seed=7, workers=1)
            made[split] = RefGraspShards(folder, split)
        return made[split]

    return of


@pytest.mark.parametrize("split", ["test-seen", "val-unseen"])
def test_shipped_model_grasps_what_it_is_told(detector, split, fixed_set):
    figures = evaluate_shards(detector, fixed_set(split), progress=False)
    assert figures["n"] == 96
    assert figures["top1"] >= TOP1_FLOOR[split], figures
    assert figures["mask_iou"] >= MASK_IOU_FLOOR[split], figures


def test_ensembling_carries_the_types_the_network_never_saw(detector, fixed_set):
    figures = evaluate_shards(detector, fixed_set("val-unseen"), progress=False, method="maplegrasp+ensemble")
    assert figures["top1"] >= ENSEMBLE_TOP1_FLOOR, figures
    assert figures["top1"] > evaluate_shards(detector, fixed_set("val-unseen"), progress=False)["top1"] + 0.2, figures


def test_the_latency_bench_times_two_pipelines_and_the_two_layouts_rank_the_same_grasps(tmp_path, checkpoint_path):
    figures = latency.run(frames=4, scenes=2, checkpoint=checkpoint_path, out_dir=tmp_path, progress=False)
    assert set(figures["pipelines"]) == {"channels-last", "contiguous"} and figures["same_top_grasp"] == "4/4"
    assert figures["pipelines"]["contiguous"]["speedup"] == pytest.approx(1.0)
    assert all(f["median_ms"] > 0 for f in figures["pipelines"].values())
    assert {p.name for p in tmp_path.iterdir()} == {"latency.md", "latency.png", "latency.json"}
    assert "channels-last" in (tmp_path / "latency.md").read_text()
    ensembling = latency.run(frames=2, scenes=1, checkpoint=checkpoint_path, out_dir=None, progress=False,
                             compare="ensembling")
    assert (set(ensembling["pipelines"]) == {"ensembling", "without geometric types"}
            and ensembling["baseline"] == "without geometric types")
    text = latency.run(frames=2, scenes=1, checkpoint=checkpoint_path, out_dir=None, progress=False, compare="text")
    # reading afresh changes nothing
    assert set(text["pipelines"]) == {"warm query", "cold query"} and text["same_top_grasp"] == "2/2"
    with pytest.raises(ToolInputError, match="at least 1"):
        latency.run(frames=0, out_dir=None)
    with pytest.raises(ToolInputError, match="unknown comparison"):
        latency.run(frames=1, out_dir=None, compare="fastest")
    with pytest.raises(ToolInputError, match="memory format"):
        MapleDetector(checkpoint_path, memory_format="nhwc")
