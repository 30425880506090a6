# The default main job: the whole study on 2 CPU cores (README: Results, with its measured time).
# Larger batches than the paper; epochs is a cap: the recipe (study.yaml) stops each seed at convergence.
epochs: 300
learning_rate: 0.01     # the peak rate, after the recipe's warm-up; the plateau schedule lowers it
batch_size: 64
seeds: [1, 2, 3, 4, 5]   # training seeds, paired across models, losses and cases (docs/study.md section 12)
shuffle: epoch          # epoch: a fresh seeded batch order every epoch (Keras 2, the paper); keras: Keras 3's one permutation
recipe: converge        # docs/study.md 16: clipping, schedule, stop at convergence (epochs: the cap), best weights; paper: fixed epochs
fast: true
tune: false
validation_tasks: 2
search_workers: 0       # > 0: the search in KerasTuner's distributed mode with that many tuner processes (docs/cluster.md)
search:
  max_trials: 5
  epochs: [50, 200]
  learning_rate: [0.0003, 0.01]
  batch_size: [10, 32, 64]
# Beyond the paper (docs/study.md 14, 13), cut for 2 cores: the last whole quick study took 39.2 min in the batch
# (README: Results, Time; outputs/batch.json)
periodic:               # the periodic phase-encoding ablation of every learned model, both cases
  seeds: [1, 2, 3, 4, 5]  # the linear runs' seeds: periodic vs linear is a paired comparison
loso:                   # leave one subject out: a fold per subject (10 on the stand-in), each model trained once per
                        # fold and scored in both settings; the main runs' recipe and budget
  seeds: [1]            # one seed per fold: the CI is over subjects
