"""Two-stage MapleGrasp training on RefGraspNet shards, one run or a chain of them.

Stage I trains the mask branch (encoders, fusion, FPN, mask head) with the grasp heads
frozen; stage II trains end to end with the weighted smooth L1 loss ``w = 1 + alpha·Q_gt``
on the grasp maps (``standard-l1`` uses ``w = 1``). Seeded, resumable from ``state.pt``,
with a progress bar, a JSONL log of the curves, a checkpoint and a model card.

A run that moves a trained model onto the pretrained text encoder (``text_encoder``) first
distils its text branch (``distill_steps``): the adapter learns, from the training texts
alone, to give the token features and sentence the word branch gave, so the fusion layers
it warm-starts keep working; images come after. ``rephrase`` says a share of the samples'
forms again in the training phrasing on every draw, so the network meets free phrasing.

A config file is one run, or a chain (``stages:``): the whole recipe of a shipped model, each
stage warm-started from the one before and skipped when its checkpoint is already there, with
the data folders it needs generated when missing.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
import yaml
from torch.utils.data import ConcatDataset, DataLoader, Dataset, RandomSampler, Sampler, WeightedRandomSampler
from tqdm import tqdm

from maple_agent.data.expressions import VOCABULARY, Description
from maple_agent.data.refgrasp_sim import RefGraspShards, generate
from maple_agent.errors import ToolInputError
from maple_agent.language.phrasing import TRAIN, say
from maple_agent.perception.grasp_maps import TWO_ANGLES, rects_to_maps
from maple_agent.perception.maplegrasp import checkpoint
from maple_agent.perception.maplegrasp.model import VARIANTS, MapleGrasp, ModelConfig, normalise_input
from maple_agent.perception.maplegrasp.text import TEXT_ENCODERS, PretrainedReader, Tokenizer, reader
from maple_agent.world.scene import TYPES


@dataclass
class TrainConfig:
    data: str | list[str] = "data/refgrasp"  # one folder of shards, or several (trained on all)
    out: str = "runs/maplegrasp"
    variant: str = "maplegrasp"
    seed: int = 0
    steps: int = 4000
    batch_size: int = 32
    lr: float = 2e-3
    weight_decay: float = 1e-4
    stage1_fraction: float = 0.3
    alpha: float = 10.0
    grasp_weight: float = 10.0  # the grasp maps' loss against the mask's (their pixels are few)
    init_from: str | None = None  # warm start: the weights of an earlier run's checkpoint (those that still fit)
    head_dilations: tuple[int, ...] = (1, 1)  # the grasp head's blocks (see ModelConfig)
    type_weights: dict[str, float] = field(default_factory=dict)  # draw weight per target type (others 1)
    text_encoder: str = "words"  # what reads the query: the word branch or the pretrained encoder (text.py)
    distill_steps: int = 0  # first train the text adapter to read as ``init_from``'s word branch did
    distill_lr: float = 1e-3
    rephrase: float = 0.0  # share of draws whose form is said again in the training phrasing
    threads: int = 2
    log_every: int = 50
    save_every: int = 500
    ablation: bool = False  # a small equal-budget run for the ablation table (ships as ablation-<variant>)
    command: str = field(default="")

    @classmethod
    def from_file(cls, path: str | Path, **overrides) -> TrainConfig:
        """One run's config; a chain's file gives its last stage (see ``load_chain``)."""
        return load_chain(path, **overrides)[-1]

    @classmethod
    def checked(cls, where: str = "config", **values) -> TrainConfig:
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise ToolInputError(f"unknown keys in {where}: {sorted(unknown)}")
        if "head_dilations" in values:
            values["head_dilations"] = tuple(int(d) for d in values["head_dilations"])
        config = cls(**values)
        if config.text_encoder not in TEXT_ENCODERS:
            raise ToolInputError(f"text_encoder must be one of {TEXT_ENCODERS}, got {config.text_encoder!r}")
        if config.distill_steps and (config.text_encoder == "words" or not config.init_from):
            raise ToolInputError("distill_steps needs text_encoder all-minilm-l6-v2 and an init_from model to distil "
                                 "from")
        if not 0.0 <= config.rephrase <= 1.0:
            raise ToolInputError(f"rephrase must lie in [0, 1], got {config.rephrase}")
        if config.variant not in VARIANTS:
            raise ToolInputError(f"variant must be one of {VARIANTS}, got {config.variant!r}")
        unknown_types = set(config.type_weights) - set(TYPES)
        if unknown_types:
            raise ToolInputError(f"type_weights names unknown object types {sorted(unknown_types)}; known: "
                                 f"{sorted(TYPES)}")
        if any(not w > 0 for w in config.type_weights.values()):
            raise ToolInputError(f"type_weights must be positive, got {config.type_weights}")
        return config


CHAIN_KEYS = ("defaults", "data", "stages")


def load_chain(path: str | Path, **overrides) -> list[TrainConfig]:
    """The runs of a config file in order: one, or a chain's ``stages``, each with the chain's
    ``defaults`` and warm-started from the stage before unless it names its own ``init_from``.
    ``overrides`` (the command line's) apply to the last stage; ``threads`` to every one."""
    path = Path(path)
    if not path.is_file():
        raise ToolInputError(f"no training config at {path}")
    values = yaml.safe_load(path.read_text()) or {}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "stages" not in values:
        return [TrainConfig.checked(str(path), **{**values, **overrides})]
    unknown = set(values) - set(CHAIN_KEYS)
    if unknown:
        raise ToolInputError(f"unknown keys in chain {path}: {sorted(unknown)}; a chain has {', '.join(CHAIN_KEYS)}")
    runs: list[TrainConfig] = []
    for i, stage in enumerate(values["stages"]):
        merged = {**values.get("defaults", {}), **stage}
        if runs and "init_from" not in stage:
            merged["init_from"] = str(Path(runs[-1].out) / "checkpoint.pt")
        if "threads" in overrides:
            merged["threads"] = overrides["threads"]
        if i == len(values["stages"]) - 1:
            merged.update(overrides)
        runs.append(TrainConfig.checked(f"{path} stage {i}", **merged))
    return runs


def chain_data(path: str | Path) -> dict[str, dict]:
    """The data folders a chain file declares: folder → ``generate``'s ``n`` and ``seed``."""
    values = yaml.safe_load(Path(path).read_text()) or {}
    if "stages" not in values:
        return {}  # a single run's ``data`` is its list of folders
    return {str(folder): dict(spec) for folder, spec in (values.get("data") or {}).items()}


def train_chain(path: str | Path, progress: bool = True, **overrides) -> Path:
    """Train the stages of a config file after the last one whose checkpoint is there,
    generating the declared data folders a stage needs first; returns the last checkpoint."""
    runs, data = load_chain(path, **overrides), chain_data(path)
    command = "maple-agent train --config " + str(path)
    done = [i for i, run in enumerate(runs) if (Path(run.out) / "checkpoint.pt").is_file()]
    for run in runs[done[-1] + 1 if done else 0 :]:
        for folder in [run.data] if isinstance(run.data, str) else run.data:
            if folder in data and not (Path(folder) / "manifest-train.json").is_file():
                generate("train", int(data[folder]["n"]), folder, seed=int(data[folder]["seed"]), workers=run.threads)
        run.command = run.command or command
        train(run, progress)
    return Path(runs[-1].out) / "checkpoint.pt"


class MapleSamples(Dataset):
    """RefGraspNet samples as network inputs and dense targets; the text stays a string, read
    per batch by the model's reader (a frozen encoder caches each text's reading once)."""

    def __init__(self, shards: RefGraspShards, rephrase: float = 0.0, seed: int = 0) -> None:
        self.shards, self.rephrase = shards, rephrase
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.shards)

    def __getitem__(self, index: int) -> dict:
        s = self.shards[index]
        maps = rects_to_maps(s["rects"], s["mask"].shape)
        return {
            "rgb": torch.from_numpy(np.ascontiguousarray(s["rgb"])),
            "depth": torch.from_numpy(s["depth"].astype(np.float32)),
            "mask": torch.from_numpy((s["mask"] > 0).astype(np.float32))[None],
            "maps": torch.from_numpy(maps),
            "text": self.text(s),
        }

    def text(self, sample: dict) -> str:
        if "form" in sample and self.rng.random() < self.rephrase:
            return say(Description.from_json(sample["form"]), self.rng, TRAIN)
        return str(sample["text"])


def grasp_loss(predicted: torch.Tensor, maps: torch.Tensor, alpha: float, weighted: bool = True) -> torch.Tensor:
    """Smooth L1 on the (B, 4, H, W) grasp maps against ``rects_to_maps``' (B, 5, H, W)
    targets, weighted by ``w = 1 + alpha·Q_gt`` (``weighted=False``: the standard loss);
    the angle counts only where it is learnable, and where two perpendicular angles are
    right the target is whichever the prediction is nearer (in the doubled angle they are
    opposite vectors)."""
    target, angles = maps[:, :4], maps[:, 4:]
    nearer = torch.where((predicted[:, 1:3].detach() * target[:, 1:3]).sum(1, keepdim=True) < 0, -1.0, 1.0)
    flip = torch.where(angles == TWO_ANGLES, nearer, 1.0)
    target = torch.cat([target[:, :1], target[:, 1:3] * flip, target[:, 3:]], dim=1)
    weight = 1.0 + alpha * target[:, :1] if weighted else torch.ones_like(target[:, :1])
    per_pixel = F.smooth_l1_loss(predicted, target, reduction="none", beta=0.1)
    per_pixel = torch.cat([per_pixel[:, :1], per_pixel[:, 1:3] * (angles > 0), per_pixel[:, 3:]], dim=1)
    return (weight * per_pixel).mean()


def losses(model: MapleGrasp, text_reader: Tokenizer | PretrainedReader, batch: dict, alpha: float, grasp: bool,
           grasp_weight: float = 10.0) -> dict[str, torch.Tensor]:
    image = normalise_input(batch["rgb"], batch["depth"])
    out = model(image, text_reader.encode(list(batch["text"])))
    mask = batch["mask"]
    bce = F.binary_cross_entropy_with_logits(out.mask_logits, mask)
    probability = torch.sigmoid(out.mask_logits)
    overlap = 2 * (probability * mask).flatten(1).sum(1) + 1
    dice = 1 - overlap / (probability.flatten(1).sum(1) + mask.flatten(1).sum(1) + 1)
    terms = {"mask_bce": bce, "mask_dice": dice.mean()}
    if grasp:
        weighted = model.config.variant != "standard-l1"
        terms["grasp"] = grasp_weight * grasp_loss(out.grasp_maps, batch["maps"], alpha, weighted)
    terms["total"] = sum(terms.values())
    return terms


def warm_start(model: MapleGrasp, warm: MapleGrasp) -> list[str]:
    """Copy every weight of ``warm`` that still fits ``model`` (same name and shape); the
    names left at their fresh initialisation (a grasp head of another shape) are returned."""
    theirs = warm.state_dict()
    ours = model.state_dict()
    fitting = {k: v for k, v in theirs.items() if k in ours and ours[k].shape == v.shape}
    model.load_state_dict(fitting, strict=False)
    return sorted(set(ours) - set(fitting))


def _token_words(text: str, spans: list[tuple[int, int] | None]) -> list[int]:
    """For each encoder token, the index of the word-branch word it lies in (-1: none)."""
    word_spans = [m.span() for m in re.finditer(r"[a-z]+", text.lower())]  # text.words' reading, with places
    return [next((i for i, (a, b) in enumerate(word_spans) if span is not None and a <= span[0] < b), -1)
            for span in spans]


def distill_text(model: MapleGrasp, teacher: MapleGrasp, teacher_reader: Tokenizer, texts: list[str],
                 config: TrainConfig,
                 progress: bool = True) -> list[dict]:
    """Train ``model.text`` (the adapter) so that each token reads as the teacher's word branch
    read its word, and the sentence as its sentence (mean squared error, on ``texts``)."""
    student_reader = PretrainedReader()
    rng = np.random.default_rng(config.seed)
    optimiser = torch.optim.AdamW(model.text.parameters(), lr=config.distill_lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, config.distill_lr, total_steps=config.distill_steps,
                                                   pct_start=0.05)
    teacher.eval()
    curve = []
    for step in tqdm(range(1, config.distill_steps + 1), desc="distil text", unit="step", disable=not progress):
        batch = [texts[i] for i in rng.integers(len(texts), size=config.batch_size * 2)]
        with torch.no_grad():
            target_tokens, target_sentence, _ = teacher.text(teacher_reader.encode(batch))
        read = student_reader.encode(batch)
        tokens, sentence, _ = model.text(read)
        align = torch.full(read.words.shape, -1, dtype=torch.long)
        for row, text in enumerate(batch):
            index = _token_words(text, student_reader.encoder.offsets(text))
            align[row, : len(index)] = torch.tensor(index)
        aligned = (align >= 0) & read.words & (align < target_tokens.shape[1])
        wanted = target_tokens[torch.nonzero(aligned)[:, 0], align[aligned]]
        token_loss = F.mse_loss(tokens[aligned], wanted)
        sentence_loss = F.mse_loss(sentence, target_sentence)
        optimiser.zero_grad(set_to_none=True)
        (token_loss + sentence_loss).backward()
        optimiser.step()
        schedule.step()
        if step % config.log_every == 0 or step == config.distill_steps:
            curve.append({"distill_step": step, "token_mse": round(token_loss.item(), 5),
                          "sentence_mse": round(sentence_loss.item(), 5)})
    return curve


def _texts(folders: list[str]) -> list[str]:
    """Every stored text of the train shards in ``folders``, read without the images."""
    found: list[str] = []
    for folder in folders:
        for file in sorted(Path(folder).glob("train-*.npz")):
            with np.load(file, allow_pickle=False) as shard:
                found += [str(t) for t in shard["text"]]
    return found


def _set_grasp_heads_trainable(model: MapleGrasp, trainable: bool) -> None:
    for p in model.grasp_head.parameters():
        p.requires_grad_(trainable)


def training_sampler(shards: list[RefGraspShards], type_weights: dict[str, float],
                     generator: torch.Generator) -> Sampler:
    """Shuffled epochs; with ``type_weights``, draws with replacement that favour the
    target types which lose the most grasps (hard-example emphasis, test sets untouched)."""
    if not type_weights:
        return RandomSampler(range(sum(len(s) for s in shards)), generator=generator)
    weights = [type_weights.get(t, 1.0) for s in shards for t in s.target_types()]
    return WeightedRandomSampler(weights, num_samples=len(weights), replacement=True, generator=generator)


def train(config: TrainConfig, progress: bool = True) -> Path:
    """Train (or resume) a run; returns the checkpoint path."""
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    torch.set_num_threads(config.threads)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    text_reader = reader(config.text_encoder, VOCABULARY)
    # Shuffled access touches every shard: keep them all in RAM (~30 MB per 256 samples).
    folders = [config.data] if isinstance(config.data, str) else list(config.data)
    shards = [RefGraspShards(f, "train", cache_shards=1_000_000) for f in folders]
    train_set = ConcatDataset([MapleSamples(s, config.rephrase, config.seed + i) for i, s in enumerate(shards)])
    model = MapleGrasp(ModelConfig(vocabulary_size=len(text_reader.vocabulary), variant=config.variant,
                                   head_dilations=config.head_dilations,
                                   text_encoder=config.text_encoder))
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimiser, config.lr, total_steps=config.steps, pct_start=0.05)
    warm_meta, fresh, distilled = None, [], []
    state_path = out / "state.pt"
    if config.init_from:
        warm, warm_reader, warm_meta = checkpoint.load(config.init_from)
        fresh = warm_start(model, warm)
        if config.distill_steps and not state_path.is_file():
            distilled = distill_text(model, warm, warm_reader, _texts(folders), config, progress)
    step, elapsed = 0, 0.0
    if state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        step, elapsed = int(state["step"]), float(state["elapsed"])
        torch.set_rng_state(state["torch_rng"])
    generator = torch.Generator().manual_seed(config.seed + step)
    loader = DataLoader(train_set, batch_size=config.batch_size, drop_last=True,
                        sampler=training_sampler(shards, config.type_weights, generator))
    stage1_steps = int(config.stage1_fraction * config.steps)
    log = (out / "curves.jsonl").open("a")
    bar = tqdm(total=config.steps, initial=step, desc=f"train {config.variant}", unit="step", disable=not progress)
    model.train()
    started = time.perf_counter() - elapsed
    while step < config.steps:
        for batch in loader:
            if step >= config.steps:
                break
            in_stage2 = step >= stage1_steps
            _set_grasp_heads_trainable(model, in_stage2)
            terms = losses(model, text_reader, batch, config.alpha, grasp=in_stage2, grasp_weight=config.grasp_weight)
            optimiser.zero_grad(set_to_none=True)
            terms["total"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            optimiser.step()
            schedule.step()
            step += 1
            bar.update(1)
            if step % config.log_every == 0:
                record = {"step": step, "stage": 2 if in_stage2 else 1, "lr": schedule.get_last_lr()[0]}
                record.update({k: round(v.item(), 5) for k, v in terms.items()})
                record["seconds"] = round(time.perf_counter() - started, 1)
                log.write(json.dumps(record) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{record['total']:.3f}", stage=record["stage"])
            if step % config.save_every == 0 or step == config.steps:
                torch.save(
                    {
                        "model": model.state_dict(),
                        "optimiser": optimiser.state_dict(),
                        "schedule": schedule.state_dict(),
                        "step": step,
                        "elapsed": time.perf_counter() - started,
                        "torch_rng": torch.get_rng_state(),
                    },
                    state_path,
                )
    bar.close()
    log.close()
    model.eval()
    meta = {
        "train_config": asdict(config),
        "train_samples": len(train_set),
        "train_seconds": round(time.perf_counter() - started, 1),
        "params": sum(p.numel() for p in model.parameters()),
        "torch": str(torch.__version__),
        "python": sys.version.split()[0],
        "warm_start": warm_meta,  # the earlier run this one continued, with its own config and time
        "fresh_weights": fresh,  # what the warm start could not fill (trained from scratch here)
        "distilled": distilled[-1:] if distilled else None,  # the text adapter's last distillation losses
    }
    path = out / "checkpoint.pt"
    checkpoint.save(path, model, text_reader, meta)
    return path


CARD_SPLITS = ("test-seen", "test-paraphrase", "test-unseen")


def ship(run_checkpoint: Path, config: TrainConfig, eval_n: int = 500) -> Path:
    """Evaluate a finished run on fresh test scenes and install it, with its model card, in the package."""
    import shutil

    figures = card_figures(run_checkpoint, config.variant, eval_n)
    target = checkpoint.shipped_checkpoint(config.variant, config.ablation)
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run_checkpoint, target)
    _, _, meta = checkpoint.load(target)
    curves_path = Path(config.out) / "curves.jsonl"
    curves = [json.loads(line) for line in curves_path.read_text().splitlines()] if curves_path.is_file() else []
    write_card(target, meta, figures, curves[-1] if curves else None)
    return target


def remeasure(target: Path, eval_n: int = 500) -> Path:
    """Re-measure a shipped checkpoint's card figures with this code: the weights stay, the
    figures follow what turns the network's maps into grasps (``extract_grasps``) and the rules."""
    target = Path(target)
    record = target.with_suffix(".json")
    if not record.is_file():
        raise ToolInputError(f"{record} is missing: a shipped checkpoint has its figures file beside it")
    _, _, meta = checkpoint.load(target)
    figures = card_figures(target, meta["train_config"]["variant"], eval_n)
    write_card(target, meta, figures, json.loads(record.read_text()).get("last_losses"))
    return target


def card_figures(path: Path, variant: str, eval_n: int) -> list[dict]:
    """The card's figures: the network on both test splits, and with mask ensembling (the
    shipped perception path) where the shipped ensembling setting was swept for these weights."""
    from maple_agent.perception.ensemble import EnsembleConfig
    from maple_agent.training.evaluate import evaluate

    variants = [variant]
    if variant == "maplegrasp" and EnsembleConfig.load().checkpoint_sha256 == checkpoint.sha256(path):
        variants.append("maplegrasp+ensemble")
    return [evaluate(split, eval_n, path, v) for v in variants for split in CARD_SPLITS]


def write_card(target: Path, meta: dict, figures: list[dict], last_losses: dict | None) -> None:
    """A shipped checkpoint's figures file (the record) and its model card, made from it."""
    from maple_agent.training.model_card import write_model_card

    target.with_suffix(".json").write_text(json.dumps({"meta": meta, "figures": figures, "last_losses": last_losses},
                                                      indent=2))
    write_model_card(target.with_suffix(".md"), meta, figures, last_losses)
