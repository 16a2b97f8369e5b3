# The shipped MapleGrasp, the whole recipe from nothing in one chain:
#   maple-agent train --config configs/maplegrasp.yaml --ship
# Each stage is warm-started from the one before (its runs/<stage>/checkpoint.pt) and skipped
# when that checkpoint is already there; a data folder a stage needs is generated first
# (maple-agent data generate --split train --n N --out FOLDER --seed SEED). The first ten
# stages trained the word-branch model (about 12.5 h on 2 CPU threads, see the model card);
# the last moves it onto the frozen pretrained text encoder: it distils the adapter from the
# word branch on the texts alone, then trains on images with half the forms said again in
# the training phrasing on every draw.
defaults:
  variant: maplegrasp
  batch_size: 32
  alpha: 10.0
  grasp_weight: 10.0
  stage1_fraction: 0.0
  head_dilations: [1, 2, 4, 8]
  threads: 2
  save_every: 250
data:
  data/refgrasp: {n: 32768, seed: 0}
  data/refgrasp-s1: {n: 32768, seed: 1}
  data/refgrasp-s2: {n: 32768, seed: 2}
  data/refgrasp-s3: {n: 32768, seed: 3}
  data/refgrasp-s4: {n: 32768, seed: 4}
  data/refgrasp-s5: {n: 32768, seed: 5}
  data/refgrasp-s6: {n: 32768, seed: 6}
  data/refgrasp-s7: {n: 32768, seed: 7}
  data/refgrasp-s8: {n: 32768, seed: 8}
  data/refgrasp-s12: {n: 32768, seed: 12}
  data/refgrasp-s13: {n: 32768, seed: 13}
  data/refgrasp-s14: {n: 24576, seed: 14}
stages:
  # from scratch: stage I (mask only) for the first 30 % of steps
  - {out: runs/maplegrasp, data: data/refgrasp, seed: 0, steps: 5000, lr: 0.002, stage1_fraction: 0.3, head_dilations: [1, 1]}
  - {out: runs/maplegrasp-stage2, data: data/refgrasp, seed: 1, steps: 1500, lr: 0.001, head_dilations: [1, 1]}
  - {out: runs/maplegrasp-stage3, data: data/refgrasp, seed: 2, steps: 1900, lr: 0.0007, head_dilations: [1, 1]}
  # a dilated grasp head (fresh weights; the rest warm): an object's angle is read from its outline
  - {out: runs/maplegrasp-stage5, data: [data/refgrasp, data/refgrasp-s1], seed: 5, steps: 4000, lr: 0.001}
  - {out: runs/maplegrasp-stage6, data: [data/refgrasp, data/refgrasp-s1], seed: 6, steps: 6000, lr: 0.0005}
  # fresh folders each stage: a stage on folders it never saw gained ~3 points of test-seen Top-1
  - {out: runs/maplegrasp-stage7, data: [data/refgrasp-s2, data/refgrasp-s3], seed: 7, steps: 5000, lr: 0.0003}
  - {out: runs/maplegrasp-stage8, data: [data/refgrasp-s4, data/refgrasp-s5], seed: 8, steps: 5000, lr: 0.0003}
  - {out: runs/maplegrasp-stage9, data: [data/refgrasp-s6, data/refgrasp-s7], seed: 9, steps: 5000, lr: 0.0003}
  - {out: runs/maplegrasp-stage11, data: [data/refgrasp-s8], seed: 11, steps: 2000, lr: 0.0003, type_weights: {wedge: 3.0, bottle: 2.0, mug: 2.0}}
  - {out: runs/maplegrasp-stage12, data: [data/refgrasp-s12, data/refgrasp-s13], seed: 12, steps: 2500, lr: 0.0003}
  # the pretrained text encoder (frozen) with a trained adapter; free phrasing
  - {out: runs/maplegrasp-minilm, data: [data/refgrasp-s14], seed: 14, steps: 2000, lr: 0.0003,
     text_encoder: all-minilm-l6-v2, distill_steps: 1500, rephrase: 0.5}
