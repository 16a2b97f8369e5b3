# Stage 5 (the shipped model until stage 6). Stage II with a wide-view grasp head (dilations 1, 2, 4, 8: it sees a
# whole object, so it can read the grasp angle from the outline) and the angle supervised
# only where it is known (see grasp_maps.rects_to_maps), the head trained from scratch on
# stage 3's encoders, fusion and mask head, on twice the data. The chain:
#   maple-agent train --config configs/maplegrasp.yaml          (run 1, 5000 steps)
#   maple-agent train --config configs/maplegrasp-stage2.yaml   (1500 steps)
#   maple-agent train --config configs/maplegrasp-stage3.yaml   (1900 steps)
#   maple-agent data generate --split train --n 32768 --out data/refgrasp-s1 --seed 1 --workers 1
#   maple-agent train --config configs/maplegrasp-stage5.yaml --ship
data: [data/refgrasp, data/refgrasp-s1]
out: runs/maplegrasp-stage5
variant: maplegrasp
init_from: runs/maplegrasp-stage3/checkpoint.pt
head_dilations: [1, 2, 4, 8]
seed: 5
steps: 4000
batch_size: 32
lr: 0.001
stage1_fraction: 0.0
alpha: 10.0
grasp_weight: 10.0
threads: 2
save_every: 250
