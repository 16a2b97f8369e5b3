# Stage II continued from stage 2 (a longer, gentler run; the grasp head was still learning).
#   maple-agent train --config configs/maplegrasp-stage3.yaml
data: data/refgrasp
out: runs/maplegrasp-stage3
variant: maplegrasp
init_from: runs/maplegrasp-stage2/checkpoint.pt
seed: 2
steps: 1900
batch_size: 32
lr: 0.0007
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
