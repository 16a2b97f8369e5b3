# Stage II on rank-ordered grasp maps (a shared centre belongs to the best-ranked grasp,
# so the angle target is one angle, not the mean of two), from stage 3's weights.
# The shipped model is this run; the chain is
#   maple-agent train --config configs/maplegrasp.yaml          (run 1, 5000 steps)
#   maple-agent train --config configs/maplegrasp-stage2.yaml   (1500 steps)
#   maple-agent train --config configs/maplegrasp-stage3.yaml   (1900 steps)
#   maple-agent train --config configs/maplegrasp-stage4.yaml --ship
data: data/refgrasp
out: runs/maplegrasp-stage4
variant: maplegrasp
init_from: runs/maplegrasp-stage3/checkpoint.pt
seed: 3
steps: 4000
batch_size: 32
lr: 0.0007
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
