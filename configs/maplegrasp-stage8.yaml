# Stage II continued from the shipped stage 7 on two more train folders it never saw (seeds 4
# and 5), for the reason stage 7 had (fresh scenes beat re-reading old ones; two folders fit in
# RAM, ~9.2 GB). The chain is stage 7's, then:
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s4 --seed 4 --workers 2
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s5 --seed 5 --workers 2
#   maple-agent train --config configs/maplegrasp-stage8.yaml --ship
# Its time: two threads, paused (SIGSTOP) for about 20 minutes while logging benchmarks ran
# and slowed by tests beside it at times; the card's train_seconds counts the wall time.
data: [data/refgrasp-s4, data/refgrasp-s5]
out: runs/maplegrasp-stage8
variant: maplegrasp
init_from: runs/maplegrasp-stage7/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 8
steps: 5000
batch_size: 32
lr: 0.0003
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
