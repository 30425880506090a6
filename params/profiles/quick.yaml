# The default main job: the whole study on 2 CPU cores in about 48 minutes (README: Results).
# Larger batches and fewer epochs than the paper; see the README for what it reaches.
epochs: 300
learning_rate: 0.003
batch_size: 32
seeds: [1, 2, 3, 4, 5]   # training seeds, paired across models, losses and cases (STUDY.md section 12)
shuffle: epoch          # epoch: a fresh seeded batch order every epoch (Keras 2, the paper); keras: Keras 3's one permutation
fast: true
tune: false
validation_tasks: 2
search_workers: 0       # > 0: the search in KerasTuner's distributed mode with that many tuner processes (README "On a cluster")
search:
  max_trials: 5
  epochs: [50, 200]
  learning_rate: [0.0003, 0.01]
  batch_size: [10, 32, 64]
# Beyond the paper (STUDY.md 14, 13), cut to keep `make study` near 45 minutes on 2 cores (measured: 47.7):
periodic:               # the periodic phase-encoding ablation of every learned model, both cases
  seeds: [1, 2]         # 2 of the 5 seeds (the paper profile runs all 10)
loso:                   # leave one subject out: 10 folds x 2 settings
  seeds: [1]            # one seed per fold: the CI is over subjects
  epochs: 30            # 30 of the main runs' 300 epochs (the paper profile runs its full 500)
  batch_size: 64
