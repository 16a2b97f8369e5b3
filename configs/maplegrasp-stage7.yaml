# Stage II continued from the shipped stage 6 on scenes it never saw: two new train folders
# (seeds 2 and 3; all four folders would not fit in RAM, ~150 KB a decoded sample), because
# by stage 6 the network had read data/refgrasp's scenes about 13 times and
# data/refgrasp-s1's about 5 times (588,800 sample reads over five runs). The chain is stage 6's, then:
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s2 --seed 2 --workers 2
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s3 --seed 3 --workers 2
#   maple-agent train --config configs/maplegrasp-stage7.yaml --ship
# Its time: steps 1-500 ran on one thread beside benchmark jobs (~30 min), then it was resumed
# on two threads alone; the card's train_seconds counts both.
data: [data/refgrasp-s2, data/refgrasp-s3]
out: runs/maplegrasp-stage7
variant: maplegrasp
init_from: runs/maplegrasp-stage6/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 7
steps: 5000
batch_size: 32
lr: 0.0003
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
