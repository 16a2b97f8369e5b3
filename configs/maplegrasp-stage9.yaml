# Stage II continued from the shipped stage 8 on two more train folders it never saw (seeds 6
# and 7), as stages 7 and 8 were (fresh scenes beat re-reading old ones; two folders fit in
# RAM). The chain is stage 8's, then:
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s6 --seed 6 --workers 2
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s7 --seed 7 --workers 2
#   maple-agent train --config configs/maplegrasp-stage9.yaml --ship
# Its time: two threads, niced (19) and slowed by evaluation probes beside it for part of the
# run; the card's train_seconds counts the wall time.
data: [data/refgrasp-s6, data/refgrasp-s7]
out: runs/maplegrasp-stage9
variant: maplegrasp
init_from: runs/maplegrasp-stage8/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 9
steps: 5000
batch_size: 32
lr: 0.0003
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
