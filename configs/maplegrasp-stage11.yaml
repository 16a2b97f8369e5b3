# Stage II continued from stage 9 on a train folder it never saw (seed 8), with the target
# types that lose the most grasps on val (wedge, bottle, mug; `eval perception --split val
# --n 1000 --json`, under failures.by_type) drawn two to three times as often. The chain
# is stage 9's (configs/maplegrasp-stage9.yaml), then:
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s8 --seed 8 --workers 2
#   maple-agent train --config configs/maplegrasp-stage11.yaml --ship
data: [data/refgrasp-s8]
out: runs/maplegrasp-stage11
variant: maplegrasp
init_from: runs/maplegrasp-stage9/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 11
steps: 2000
batch_size: 32
lr: 0.0003
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
type_weights: {wedge: 3.0, bottle: 2.0, mug: 2.0}
threads: 2
save_every: 250
