# Equal-budget ablation run: `maple-agent train --config configs/ablation-standard-l1.yaml --ship --ship-eval-n 300`
data: data/refgrasp
out: runs/ablation-standard-l1
variant: standard-l1
ablation: true
seed: 0
steps: 1000
batch_size: 32
lr: 0.002
stage1_fraction: 0.3
alpha: 10.0
threads: 2
