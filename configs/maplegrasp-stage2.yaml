# Stage II again, from the first run's weights, after the grasp head died there (sigmoid
# quality output saturated at the all-zero map). The shipped model continues it (see
# configs/maplegrasp-stage5.yaml for the whole chain).
data: data/refgrasp
out: runs/maplegrasp-stage2
variant: maplegrasp
init_from: runs/maplegrasp/checkpoint.pt
seed: 1
steps: 1500
batch_size: 32
lr: 0.001
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
