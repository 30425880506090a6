# The default main job: the whole study on 2 CPU cores in about 20 minutes.
# Larger batches and fewer epochs than the paper; see the README for what it reaches.
epochs: 300
learning_rate: 0.003
batch_size: 32
seeds: [1, 2, 3, 4, 5]   # training seeds, paired across models, losses and cases (STUDY.md section 12)
shuffle: epoch          # epoch: a fresh seeded batch order every epoch (Keras 2, the paper); keras: Keras 3's one permutation
fast: true
tune: false
validation_tasks: 2
search:
  max_trials: 5
  epochs: [50, 200]
  learning_rate: [0.0003, 0.01]
  batch_size: [10, 32, 64]
