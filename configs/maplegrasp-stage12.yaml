# Stage II continued from the shipped stage 11 on two more train folders it never saw (seeds 12
# and 13), as stage 9 was (5000 steps on two fresh folders gave +3 points of test-seen Top-1;
# stage 11's 2000 steps on one folder with type weights gave +0.2; 2500 steps fit this session's hour on a
# machine that ran 1.5 s a step). The chain is stage 11's
# (configs/maplegrasp-stage11.yaml; its run checkpoint is the shipped file), then:
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s12 --seed 12 --workers 2
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s13 --seed 13 --workers 2
#   maple-agent train --config configs/maplegrasp-stage12.yaml --ship
data: [data/refgrasp-s12, data/refgrasp-s13]
out: runs/maplegrasp-stage12
variant: maplegrasp
init_from: runs/maplegrasp-stage11/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 12
steps: 2500
batch_size: 32
lr: 0.0003
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
