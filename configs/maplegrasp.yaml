# The shipped MapleGrasp model: `maple-agent train --config configs/maplegrasp.yaml`
data: data/refgrasp
out: runs/maplegrasp
variant: maplegrasp
seed: 0
steps: 5000
batch_size: 32
lr: 0.002
stage1_fraction: 0.3
alpha: 10.0
threads: 2
